"""Energy dissipated by each mechanism of a run, from the integrator's ledger recorded in the trajectory.

The native integrator credits every dissipative mechanism with its exact share of each dissipative kick's
kinetic-energy change (``MagnetRigidDipoleIntegrator``'s ledger, :meth:`omm_magnets.native.integrator.Dissipation.
energies`), less what the mechanism stores (the tangential springs of the DEM contact); the reporter writes the
cumulative values as the energies ``dissipated_<mechanism>`` of every frame, and the springs' energy as
``tangential_spring``. So the split is exact at every frame, however far apart the frames are, and the mechanisms
add up to the total energy lost to the integration error of the conservative part (``energy_budget``'s closure).
"""
from __future__ import annotations

import numpy as np

PREFIX = "dissipated_"


def dissipation_by_mechanism(energies: dict) -> dict:
    """``{mechanism: cumulative dissipated energy (J) per frame, relative to the first frame}`` of a trajectory's
    ``energies`` (mechanisms as the ledger names them: ``sphere_normal_damping``, ``sphere_tangential``,
    ``table_normal_damping``, ``table_tangential``, ``table_friction``, ``contact_damping``); empty when the run
    recorded no ledger (the custom integrator, a conservative run)."""
    result = {}
    for name, values in energies.items():
        if name.startswith(PREFIX) and name != "dissipated_total":
            values = np.asarray(values, float)
            result[name[len(PREFIX):]] = values - values[0]
    return result


__all__ = ["dissipation_by_mechanism"]
