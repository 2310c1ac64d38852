"""Readers of bench and flight data, and atomic writers for everything energympc outputs."""
