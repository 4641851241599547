"""Uncertain inputs (paper III-C): EKF on the DR poses and sigma-point propagation to every beam."""
