"""The stiffness x rate stability table of a study (rig.studies.figures.stability_table)."""

from __future__ import annotations

from pathlib import Path

from rig.studies.figures import stability_table
from rig.studies.study import load_study

STUDY = Path(__file__).resolve().parents[3] / "rig" / "studies" / "stiffness_rate.toml"


def test_the_table_gives_a_verdict_per_cell_and_says_what_the_verdicts_mean():
    study = load_study(STUDY, quick=True)
    (k_axis,) = [a for a in study.axes if a.key.endswith("stiffness")]
    (r_axis,) = [a for a in study.axes if a.key.endswith("rate_hz")]
    k0, k1 = k_axis.points()[:2]
    r0 = r_axis.points()[0]

    def row(k, stop, err):
        return {f"param.{k_axis.key}": k, f"param.{r_axis.key}": r0, "stop_reason": stop,
                "force_adapted_mean_error_N": err}  # fmt: skip

    far = study.tolerance_N + 1.0
    rows = [row(k0, "end", 0.0), row(k1, "end", far)]
    table = stability_table(study, rows)
    assert table is not None
    lines = table.splitlines()
    assert "held" in lines[1] and "off" in lines[2]
    assert lines[-1].startswith("held: every run ended with the force within")
    assert "off: every run ended, the force outside it" in lines[-1]
    table = stability_table(study, [row(k0, "limit", None)])
    assert "limit" in table.splitlines()[1]
