"""Object geometry: mesh I/O, checks, sampling and centring (``hoflow.geometry.mesh``).

Other submodules (``bps``, ``distance``, ...) are imported from their own modules.
"""

from hoflow.geometry.mesh import (
    Mesh,
    UnitsWarning,
    WatertightReport,
    center_mesh,
    load_mesh,
    sample_surface,
    validate_mesh,
    watertight_report,
)

__all__ = [
    "Mesh", "UnitsWarning", "WatertightReport", "center_mesh", "load_mesh", "sample_surface",
    "validate_mesh", "watertight_report",
]
