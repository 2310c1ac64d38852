"""NMPC solvers behind one interface: the IPOPT reference (:mod:`.ipopt`) and the embedded
real-time SQP (:mod:`.embedded`)."""

from __future__ import annotations

SOLVERS = ("ipopt", "embedded")
