"""The benchmarks of ``energympc bench``: the report's case (:mod:`.case`, section 4.2), the
solvers on it (:mod:`.solvers`), the OCP's state count (:mod:`.state_count`), the supervisor's own
work (:mod:`.overhead`), and the peer solvers side by side with energympc's embedded NMPC
(:mod:`.peers`; :mod:`.acados`: acados in a virtual environment of its own); the C project of the
case (:mod:`.export`).
"""
