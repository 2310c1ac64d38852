"""The controllers and what they share: the NMPC (:mod:`.nmpc`) on the OCP of :mod:`energympc.ocp`
with the warm start of its Python solver paths (:mod:`.warm_start`), the cascaded PID
(:mod:`.pid`), the input-delay compensation (:mod:`.delay`), references (:mod:`.reference`), the
energy weight's normalisation (:mod:`.tuning`) and the ``step(t, x, ref)`` interface every
controller answers (:mod:`.protocol`).
"""
