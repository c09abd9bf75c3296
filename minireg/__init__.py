"""minireg: SE(3) diffusion point-cloud registration, as a course and a small library.

Layers (each module imports only from those before it; ``tests/test_architecture.py`` fails on
an import circle): ``lie`` -> ``schedules`` -> ``ddpm`` / ``diffusion`` -> ``losses`` -> ``nets``
-> ``checkpoint`` -> ``train`` / ``inference`` -> ``metrics`` / ``evaluate`` -> ``experiments``
-> ``recipes`` -> ``cli``; ``data`` sits beside them. ``docs/architecture.md`` draws it.
"""

__version__ = "0.1.0"
