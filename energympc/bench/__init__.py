"""The report's benchmark case (:mod:`.case`, section 4.2) and the peer solvers run side by side with
energympc's embedded NMPC (:mod:`.acados`: acados in a virtual environment of its own).
"""
