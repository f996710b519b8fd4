"""Test procedures built on the shipped cycles: the WLTC a vehicle must drive (UN GTR No. 15).

:mod:`dynotools.procedures.wltc` holds the cycle classes, the downscaling and the capped-speed
cycle of GTR 15 Annex 1; :func:`wltc_for_vehicle` chains them for one vehicle.
"""

import importlib

#: the names this package gives, each from its module (imported on first use, so that reading a cycle,
#: which asks whether a name is a procedure, does not load the WLTC tables)
_WLTC_NAMES = ("CLASSES", "GTR15_TEXT", "WltcClassData", "WltcProcedure", "capped_speed_cycle", "downscale_speed_kmh",
               "downscaling_factor", "phase_distances_m", "power_to_mass_ratio_w_per_kg", "required_power_w",
               "round_half_up", "wltc_class", "wltc_for_vehicle")
__all__ = list(_WLTC_NAMES)


def __getattr__(name):
    if name in _WLTC_NAMES:
        return getattr(importlib.import_module(".wltc", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
