"""marus: motion-aware robotic 3D ultrasound, from Python.

The compounding engine of marus (PLUS-exact pixel-nearest-neighbour, trilinear and voxel-nearest-
neighbour compounding with MEAN/MAX/LATEST and PLUS's hole filling, on the GPU through wgpu or on the
CPU), PLUS sequence and volume files, an overlap-aware volume comparison, and the vision pipeline
(sweep planning from an RGB-D frame, marker re-registration, hand-eye calibration). numpy in, numpy out.

    import marus
    sweep = marus.read_sequence("SpinePhantomFreehand.igs.mha", config="PlusDeviceSet.xml")
    volume = marus.compound(sweep.frames, sweep.reference_from_image, spacing=0.5, valid=sweep.valid)
    volume.write("volume.nrrd")
    print(marus.compare(volume, marus.read_volume("plus_reference.mha")).table())

Conventions: a transform is named for what it does to a point (``reference_from_image`` maps pixel
``(column, row, 0, 1)`` to reference millimetres; PLUS calls it ``ImageToReference``); volume arrays are
indexed ``[z, y, x]`` as in SimpleITK; lengths are millimetres, angles degrees at this boundary.
"""

import os as _os

# Mesa's Vulkan device-selection layer (loaded with lavapipe) tries to reach a Wayland display and
# prints "XDG_RUNTIME_DIR is invalid" on every headless machine, once per GPU instance; marus picks its
# adapter itself, so the layer is turned off unless the user set it up (as the marus CLI does).
if "XDG_RUNTIME_DIR" not in _os.environ and "NODEVICE_SELECT" not in _os.environ:
    _os.environ["NODEVICE_SELECT"] = "1"

from ._marus import (  # noqa: E402 (the environment must be set before the extension loads)
    Calibration,
    Comparison,
    CompoundError,
    Compounder,
    ConfigError,
    FormatError,
    PipelineError,
    Plan,
    Registration,
    Sweep,
    Volume,
    __version__,
    calibrate_points,
    compare,
    compound,
    compound_plus,
    isosurface,
    plan,
    read_sequence,
    read_volume,
    register_markers,
    segment,
    synthetic_frame,
)

__all__ = [
    "Calibration",
    "Comparison",
    "CompoundError",
    "Compounder",
    "ConfigError",
    "FormatError",
    "PipelineError",
    "Plan",
    "Registration",
    "Sweep",
    "Volume",
    "__version__",
    "calibrate_points",
    "compare",
    "compound",
    "compound_plus",
    "isosurface",
    "plan",
    "read_sequence",
    "read_volume",
    "register_markers",
    "segment",
    "synthetic_frame",
]
