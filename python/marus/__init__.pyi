"""Type stubs of the marus package (the native module marus._marus, re-exported by marus)."""

from os import PathLike
from typing import Any, Literal, Mapping, Optional, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str

_Path = Union[str, "PathLike[str]"]
_Triple = Union[float, Sequence[float], npt.ArrayLike]
_Matrix = npt.ArrayLike

class _HoleFillingKernel(TypedDict, total=False):
    """One PLUS hole-filling kernel; PLUS's attribute names (``StickLengthLimit``) work too."""

    type: Literal["STICK", "NEAREST_NEIGHBOR", "GAUSSIAN", "GAUSSIAN_ACCUMULATION", "DISTANCE_WEIGHT_INVERSE"]
    size: int
    stdev: float
    minimum_known_voxels_ratio: float
    stick_length_limit: int
    number_of_sticks_to_use: int

class _Fan(TypedDict, total=False):
    """The fan mask of a curvilinear probe, pixels of the MF image (PLUS FanAnglesDeg, ...)."""

    angles_deg: Tuple[float, float]
    origin_px: Tuple[float, float]
    radius_start_px: float
    radius_stop_px: float

class _Clip(TypedDict):
    """PLUS ClipRectangleOrigin / ClipRectangleSize, pixels."""

    origin: Tuple[int, int]
    size: Tuple[int, int]

class _Extent(TypedDict, total=False):
    """A fixed output box: centre of voxel (0, 0, 0) in mm, voxels along x, y, z, optional 3x3 direction."""

    origin: Tuple[float, float, float]
    dims: Tuple[int, int, int]
    direction: _Matrix

_FillHoles = Union[bool, Sequence[_HoleFillingKernel]]
_ClipArg = Union[None, Tuple[Tuple[int, int], Tuple[int, int]], _Clip]
_ExtentArg = Union[None, "Volume", _Extent]
_Method = Literal["pnn", "linear", "vnn"]
_Compounding = Literal["mean", "max", "latest"]
_Backend = Literal["auto", "gpu", "cpu"]
_Accumulation = Literal["plus", "order-free"]

class FormatError(ValueError):
    """A sequence, volume or configuration file that cannot be read or written."""

class ConfigError(ValueError):
    """Compounding or comparison parameters that cannot run."""

class CompoundError(RuntimeError):
    """Compounding failed (no GPU adapter, GPU error, memory cap, no valid frame)."""

class PipelineError(ValueError):
    """The vision, planning, registration or calibration stage cannot run on the data."""

class Volume:
    """A voxel volume: ``array[z, y, x]`` plus origin, spacing and direction (SimpleITK's conventions)."""

    def __init__(
        self,
        array: npt.NDArray[Any],
        *,
        spacing: Optional[_Triple] = None,
        origin: Optional[_Triple] = None,
        direction: Optional[_Matrix] = None,
    ) -> None: ...
    @property
    def array(self) -> npt.NDArray[Any]:
        """The voxels, [z, y, x], uint8/float32/float64 (the array itself, not a copy)."""
    @property
    def origin(self) -> npt.NDArray[np.float64]:
        """Centre of voxel (0, 0, 0), mm, (x, y, z)."""
    @property
    def spacing(self) -> npt.NDArray[np.float64]:
        """Distance between voxel centres along x, y, z, mm."""
    @property
    def direction(self) -> npt.NDArray[np.float64]:
        """3x3 rotation whose columns are the x, y, z axes."""
    @property
    def dims(self) -> Tuple[int, int, int]:
        """Voxels along x, y, z."""
    @property
    def shape(self) -> Tuple[int, int, int]:
        """The array's shape, (nz, ny, nx)."""
    @property
    def reference_from_volume(self) -> npt.NDArray[np.float64]:
        """4x4: voxel index (x, y, z, 1) -> reference mm."""
    @property
    def metadata(self) -> dict[str, Any]:
        """What made the volume (backend, frame counts; element type for files)."""
    def write(self, path: _Path, *, compress: bool = True) -> None:
        """Writes .mha/.mhd/.nrrd/.nhdr with ITK's geometry."""

class Sweep:
    """A tracked ultrasound sweep as numpy arrays."""

    def __init__(
        self,
        frames: npt.NDArray[np.uint8],
        reference_from_image: _Matrix,
        *,
        timestamps: Optional[npt.ArrayLike] = None,
        valid: Optional[npt.ArrayLike] = None,
        segments: Optional[npt.ArrayLike] = None,
    ) -> None: ...
    @property
    def frames(self) -> npt.NDArray[np.uint8]:
        """uint8[N, H, W], MF orientation."""
    @property
    def reference_from_image(self) -> npt.NDArray[np.float64]:
        """float64[N, 4, 4]: pixel (column, row, 0, 1) -> reference mm."""
    @property
    def timestamps(self) -> npt.NDArray[np.float64]:
        """float64[N], seconds (NaN where absent)."""
    @property
    def valid(self) -> npt.NDArray[np.bool_]:
        """bool[N]: frames that can be compounded."""
    @property
    def segments(self) -> npt.NDArray[np.uint32]:
        """uint32[N]: sweep segment of each frame."""
    @property
    def image_ok(self) -> npt.NDArray[np.bool_]:
        """bool[N]: ImageStatus OK."""
    @property
    def transforms(self) -> dict[str, npt.NDArray[np.float64]]:
        """PLUS name -> float64[N, 4, 4] per-frame transforms of the file (NaN where absent)."""
    @property
    def transform_status(self) -> dict[str, list[Optional[str]]]:
        """PLUS name -> per-frame status strings."""
    @property
    def fields(self) -> dict[str, list[Optional[str]]]:
        """Other per-frame fields."""
    @property
    def header(self) -> dict[str, str]:
        """The file's header fields."""
    @property
    def warnings(self) -> list[str]:
        """What PLUS would have warned about."""
    def write(self, path: _Path, *, compress: bool = True) -> None:
        """Writes a PLUS sequence metafile (.mha / .mhd) as IGSIO does."""
    def __len__(self) -> int: ...

class Compounder:
    """A volume compounded frame by frame (live use)."""

    def __init__(
        self,
        *,
        extent: Union["Volume", _Extent],
        spacing: Optional[_Triple] = None,
        method: _Method = "pnn",
        compounding: _Compounding = "mean",
        fill_holes: Optional[_FillHoles] = None,
        clip: _ClipArg = None,
        fan: Optional[_Fan] = None,
        pixel_rejection_threshold: Optional[float] = None,
        vnn_max_distance_mm: float = 2.0,
        accumulation: Optional[_Accumulation] = None,
        backend: _Backend = "auto",
    ) -> None: ...
    def add_frame(
        self,
        image: npt.NDArray[np.uint8],
        reference_from_image: _Matrix,
        *,
        segment: int = 0,
        timestamp: float = 0.0,
        valid: bool = True,
    ) -> bool:
        """Keeps one frame; False when it is skipped (invalid or unusable pose)."""
    def set_segment_correction(self, segment: int, reference_from_segment: _Matrix) -> None:
        """Sets the rigid correction of a segment; the next snapshot re-compounds."""
    def snapshot(self) -> Volume:
        """The current volume."""
    def flush(self) -> None:
        """Compounds the frames added since the last flush."""
    @property
    def backend(self) -> str:
        """Backend and adapter."""
    @property
    def stats(self) -> dict[str, Any]:
        """Counters."""
    @property
    def dims(self) -> Tuple[int, int, int]:
        """Voxels along x, y, z."""

class Comparison:
    """Agreement of two volumes on a common grid."""

    @property
    def mae(self) -> Optional[float]: ...
    @property
    def rmse(self) -> Optional[float]: ...
    @property
    def bias(self) -> Optional[float]: ...
    @property
    def max_abs_difference(self) -> Optional[float]: ...
    @property
    def ncc(self) -> Optional[float]: ...
    @property
    def within_tolerance(self) -> Optional[float]: ...
    @property
    def within_tolerance_all(self) -> float: ...
    @property
    def tolerance(self) -> float: ...
    @property
    def coverage_a(self) -> float: ...
    @property
    def coverage_b(self) -> float: ...
    @property
    def covered_a(self) -> int: ...
    @property
    def covered_b(self) -> int: ...
    @property
    def overlap(self) -> int: ...
    @property
    def union(self) -> int: ...
    @property
    def voxels(self) -> int: ...
    @property
    def inside_both(self) -> int: ...
    @property
    def dice(self) -> float: ...
    @property
    def jaccard(self) -> float: ...
    @property
    def mean_a(self) -> Optional[float]: ...
    @property
    def mean_b(self) -> Optional[float]: ...
    def as_dict(self) -> dict[str, Any]:
        """Every metric as a dict."""
    def table(self) -> str:
        """The metrics as an aligned text table."""

class Plan:
    """A planned sweep, camera frame, mm."""

    @property
    def trajectory_camera_mm(self) -> npt.NDArray[np.float64]: ...
    @property
    def normals_camera(self) -> npt.NDArray[np.float64]: ...
    @property
    def markers_camera_mm(self) -> npt.NDArray[np.float64]: ...
    @property
    def marker_pixels(self) -> npt.NDArray[np.float64]: ...
    @property
    def end_markers(self) -> Tuple[int, int]: ...
    @property
    def key_points_camera_mm(self) -> npt.NDArray[np.float64]: ...
    @property
    def key_point_indices(self) -> npt.NDArray[np.int64]: ...
    @property
    def poses(self) -> npt.NDArray[np.float64]: ...
    @property
    def pose_in_gap(self) -> npt.NDArray[np.bool_]: ...
    @property
    def visible_fraction(self) -> float: ...
    @property
    def length_mm(self) -> float: ...
    @property
    def step_mm(self) -> float: ...
    @property
    def line_pixels(self) -> list[npt.NDArray[np.float64]]: ...

class Registration:
    """A re-registration after an object motion."""

    @property
    def after_from_before(self) -> npt.NDArray[np.float64]: ...
    @property
    def e_mc_mm(self) -> float: ...
    @property
    def e_mc_paper_mm(self) -> Optional[float]: ...
    @property
    def e_mc_max_mm(self) -> float: ...
    @property
    def marker_errors_mm(self) -> npt.NDArray[np.float64]: ...
    @property
    def excluded_markers(self) -> list[int]: ...
    @property
    def consistent(self) -> bool: ...
    @property
    def decision(self) -> Literal["resume", "abort"]: ...
    @property
    def expected_path_error_mm(self) -> float: ...
    @property
    def expected_path_error_max_mm(self) -> float: ...
    @property
    def chi_square(self) -> float: ...
    @property
    def chi_square_bound(self) -> float: ...
    @property
    def method(self) -> Literal["robust", "paper"]: ...

class Calibration:
    """A hand-eye calibration."""

    @property
    def base_from_camera(self) -> npt.NDArray[np.float64]: ...
    @property
    def residuals_mm(self) -> npt.NDArray[np.float64]: ...
    @property
    def excluded(self) -> list[int]: ...
    @property
    def rms_mm(self) -> float: ...
    @property
    def noise_sd_mm(self) -> float: ...
    @property
    def threshold_mm(self) -> float: ...

def read_volume(path: _Path, *, as_float: bool = False) -> Volume:
    """Reads .mha/.mhd/.nrrd/.nhdr (uint8, or float64 with as_float=True)."""

def segment(
    frames: npt.NDArray[np.uint8], *, pixel_mm: tuple[float, float]
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float64]]:
    """The vessel lumen in each B-mode frame (uint8[n, h, w], rows = depth, in sweep order; pixel_mm =
    (column, row) mm): masks uint8[n, h, w] (255 = lumen) and confidence float64[n] in 0-1."""

def isosurface(
    volume: Volume, *, level: float = 127.5, path: Optional[_Path] = None
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint32]]:
    """The closed surface where a uint8 volume crosses level (beyond the border counts as 0): vertices
    float64[n, 3] in reference mm and faces uint32[m, 3] wound outward; with path (.vtk, .stl, .ply)
    also written there."""

def read_sequence(
    path: _Path, *, config: Optional[_Path] = None, image_to_reference: str = "ImageToReference"
) -> Sweep:
    """Reads a PLUS sequence; reference_from_image resolved through the frame's transforms and config
    (NaN, frames invalid and a warning when it cannot be resolved without a config)."""

def compound(
    frames: npt.NDArray[np.uint8],
    reference_from_image: _Matrix,
    *,
    spacing: Optional[_Triple] = None,
    method: _Method = "pnn",
    compounding: _Compounding = "mean",
    fill_holes: Optional[_FillHoles] = None,
    clip: _ClipArg = None,
    fan: Optional[_Fan] = None,
    extent: _ExtentArg = None,
    segments: Optional[npt.ArrayLike] = None,
    corrections: Optional[Mapping[int, _Matrix]] = None,
    valid: Optional[npt.NDArray[np.bool_]] = None,
    pixel_rejection_threshold: Optional[float] = None,
    vnn_max_distance_mm: float = 2.0,
    accumulation: Optional[_Accumulation] = None,
    backend: _Backend = "auto",
) -> Volume:
    """Compounds tracked frames into a volume (GIL released); `accumulation="plus"` is PLUS-exact."""

def compound_plus(
    sequence_path: _Path,
    config_path: _Path,
    *,
    image_to_reference: str = "ImageToReference",
    method: Optional[_Method] = None,
    compounding: Optional[_Compounding] = None,
    fill_holes: bool = False,
    spacing: Optional[float] = None,
    accumulation: Optional[_Accumulation] = None,
    backend: _Backend = "auto",
) -> Volume:
    """Compounds a PLUS sequence with a PLUS config: the semantics of `marus compound --config`."""

def compare(
    a: Volume,
    b: Volume,
    *,
    grid: Union[None, Literal["a", "b"], Volume] = None,
    resampling: Literal["linear", "nearest"] = "linear",
    tolerance: float = 2.0,
    background: float = 0.0,
    names: Optional[Tuple[str, str]] = None,
) -> Comparison:
    """Resamples onto a common grid and measures agreement where both have data."""

def plan(
    rgb: npt.NDArray[np.uint8],
    depth: npt.NDArray[np.uint16],
    ir: Union[npt.NDArray[np.uint16], npt.NDArray[np.uint8]],
    intrinsics: Union[Mapping[str, Any], _Path],
    *,
    step_mm: float = 1.0,
    method: Literal["blended", "paper"] = "blended",
) -> Plan:
    """Plans a sweep from one RGB-D + IR frame (as `marus plan`)."""

def register_markers(
    before: npt.ArrayLike,
    after: npt.ArrayLike,
    *,
    path: Optional[npt.ArrayLike] = None,
    method: Literal["robust", "paper"] = "robust",
    marker_sd_mm: Tuple[float, float] = (0.7, 1.5),
    frames_averaged: int = 1,
    resume_threshold_mm: float = 10.0,
) -> Registration:
    """Re-registers the object from markers before/after a motion (as `marus register`)."""

def calibrate_points(camera_pts: npt.ArrayLike, base_pts: npt.ArrayLike) -> Calibration:
    """Hand-eye calibration base_from_camera from paired points (as `marus calibrate --pairs`)."""

def synthetic_frame(seed: int, *, occluded: bool = False) -> dict[str, Any]:
    """Renders one synthetic Azure Kinect frame with ground truth."""
