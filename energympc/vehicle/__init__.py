"""The vehicle: its parameters (validated value objects), the one symbolic model (report eq. 1-6
plus the pack), quaternions, model mismatch, the aged pack and the momentum-theory current prior.

- :mod:`.parameters` ``tvc2.yaml``, ``constraints.yaml`` as :class:`Params`, :class:`Constraints`
- :mod:`.model`      the CasADi model: states, inputs, dynamics, hover trim (one definition)
- :mod:`.quaternion` ``[qw, qx, qy, qz]`` body-to-world helpers
- :mod:`.mismatch`   a perturbed plant (report 4.1.2)
- :mod:`.ageing`     the end-of-life pack of a parameter file
- :mod:`.prior`      the synthetic current-vs-throttle prior (report 6.1)
"""
