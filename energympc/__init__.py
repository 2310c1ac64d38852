"""energympc: energy-optimal embedded NMPC for a thrust-vector-controlled (TVC) drone.

Units are SI throughout, the world frame is NED, quaternions are ``[qw, qx, qy, qz]`` and rotate
body vectors into the world frame. The model of the vehicle is defined once, symbolically, in
:mod:`energympc.model`; the OCP, the simulator and the tests all use that definition.
"""

__version__ = "0.1.0"
