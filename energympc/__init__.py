"""energympc: energy-optimal embedded NMPC for a thrust-vector-controlled (TVC) drone.

Units are SI throughout, the world frame is NED, quaternions are ``[qw, qx, qy, qz]`` and rotate
body vectors into the world frame. The model of the vehicle is defined once, symbolically, in
:mod:`energympc.vehicle.model`; the OCP, the simulator and the tests all use that definition.

The public API covers the three jobs of the toolkit (see ``docs/guide.md``)::

    import energympc as em

    params = em.load_params()                       # identify / fit: parameters, fits, readers
    man = em.get_manoeuvre("relocate_2m")           # fly: controllers, simulator, supervisor
    nmpc = em.build_nmpc(params, em.load_constraints())
    res = em.simulate(nmpc, man.reference(), 2.0, params, x0=man.x0(params))
    res.metrics["charge_used_mah"]                  # study: Pareto fronts, the bound

Every name below is imported on first use (PEP 562), so ``import energympc`` stays cheap.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> "module:attribute" (module relative to this package)
_EXPORTS = {
    # parameters and constraints (load = validate: bad files raise InputError)
    "load_params": "vehicle.parameters:load_params",
    "load_constraints": "vehicle.parameters:load_constraints",
    "Params": "vehicle.parameters:Params",
    "Constraints": "vehicle.parameters:Constraints",
    "InputError": "errors:InputError",
    # the battery (Thevenin pack: SOC and RC voltages)
    "BatteryParams": "battery:BatteryParams",
    "simulate_current_profile": "battery:simulate_current_profile",
    "ocv_cell_v": "battery:ocv_cell_v",
    "aged_params": "vehicle.ageing:aged_params",
    # the model (one symbolic definition, CasADi functions)
    "get_model": "vehicle.model:get_model",
    "param_vector": "vehicle.model:param_vector",
    "hover_trim": "vehicle.model:hover_trim",
    "STATE_NAMES": "vehicle.model:STATE_NAMES",
    "INPUT_NAMES": "vehicle.model:INPUT_NAMES",
    # controllers
    "NMPCController": "control.nmpc:NMPCController",
    "NMPCConfig": "ocp:NMPCConfig",
    "CascadedPID": "control.pid:CascadedPID",
    "build_nmpc": "supervisor.build:build_nmpc",
    "build_supervised": "supervisor.build:build_supervised",
    "Supervisor": "supervisor:Supervisor",
    "SupervisorConfig": "supervisor:SupervisorConfig",
    "normalised_tuning": "control.tuning:normalised_tuning",
    # references, manoeuvres, the simulator
    "get_manoeuvre": "simulation.manoeuvres:get_manoeuvre",
    "load_manoeuvres": "simulation.manoeuvres:load_manoeuvres",
    "SetPoint": "control.reference:SetPoint",
    "TimeSeries": "control.reference:TimeSeries",
    "Trajectory": "control.reference:Trajectory",
    "read_reference_csv": "control.reference:read_reference_csv",
    "simulate": "simulation:simulate",
    "initial_state": "simulation:initial_state",
    "Wind": "simulation:Wind",
    "SimResult": "simulation:SimResult",
    "Mismatch": "vehicle.mismatch:Mismatch",
    # studies: the Pareto front, the convex lower bound
    "pareto_study": "studies.pareto:pareto_study",
    "ParetoResult": "studies.pareto:ParetoResult",
    "StudySpec": "studies.spec:StudySpec",
    "solve_bound": "studies.bound:solve_bound",
    "problem_for_manoeuvre": "studies.bound:problem_for_manoeuvre",
    # fitting and reading bench data
    "fit_current": "identification.current:fit_current",
    "CurrentFit": "identification.current:CurrentFit",
    "read_recording": "io.readers:read_recording",
    "read_csv": "io.csv_reader:read_csv",
    "read_tyto": "io.tyto:read_tyto",
    "read_ulog": "io.ulog:read_ulog",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    target = _EXPORTS.get(name)
    if target is None:
        raise AttributeError(f"module 'energympc' has no attribute {name!r}")
    module, attr = target.split(":")
    value = getattr(importlib.import_module(f".{module}", __name__), attr)
    globals()[name] = value  # the next access is a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
