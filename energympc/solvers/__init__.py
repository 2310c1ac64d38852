"""NMPC solvers behind one interface: the IPOPT reference (:mod:`.ipopt`) and the embedded
real-time SQP (:mod:`.embedded`)."""
