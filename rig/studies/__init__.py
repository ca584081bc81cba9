"""Studies: parameter and robustness sweeps of the thesis experiment on the virtual rig
(``rig sweep``), run in parallel on Dask. A study file (:mod:`rig.studies.study`) is a base
experiment plus axes; each point is a lockstep run (:mod:`rig.studies.point`);
:mod:`rig.studies.sweep` runs them and :mod:`rig.studies.figures` draws the maps. Shipped studies:
``stiffness_rate.toml`` (the wall "of the order of 1e4 N/m", Section 5.1, against the loop rate)
and ``delay.toml`` (the overshoot at first contact against added command latency, Section 5.3).
"""
