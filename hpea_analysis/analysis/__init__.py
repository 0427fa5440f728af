"""Figures of merit and verdicts as data: metrics, loop analysis, accuracy, Appendix A, closed-loop checks, identification."""
