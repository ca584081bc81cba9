"""Calibration of the rig's signals (thesis Appendix D.1 ``AD_convert``/``DA_convert``):
the procedures (:mod:`calibration.procedures`), least-squares fitting and tolerances
(:mod:`calibration.fitting`), operator prompts (:mod:`calibration.prompts`), the rig session
and file (:mod:`calibration.session`), ``rig calibrate`` (:mod:`calibration.cli`) and the
exceptions (:mod:`calibration.errors`)."""
