"""Whole-body control for deployment: trajectory smoothing (JAX), 200 Hz mink tracking, a
CPU MuJoCo deployment loop, and the JAX-IK-vs-mink comparison. See docs/control.md."""
