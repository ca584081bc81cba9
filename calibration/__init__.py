"""Calibration procedures, least-squares fitting and operator prompts for the rig's signals."""
