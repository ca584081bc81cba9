"""The thesis maths: the adaptive sliding-mode controller, its parameters, the nominal arm model
(compliance frame, eq. (2.5)) and the reference trajectories (Lanzon 1997, Chapters 2-4,
Appendix D)."""
