"""Classical registration baselines through Open3D: ICP, FGR and RANSAC on FPFH features.

Each baseline is a :class:`~minireg.methods.RegistrationMethod`, the learned models' interface:
``method(source (N, 3), model (M, 3)) -> H (4, 4)``, float32 tensors, ``H = T_model_from_source``
(``H . source ~ model``). The rows match the paper's Table 1: ``ICP``, ``ICP (point-to-plane)``,
``FGR``, ``FGR + ICP``, ``RANSAC``, ``RANSAC + ICP`` (the "+ ICP" rows refine the global estimate
with point-to-plane ICP). :func:`refined` puts the same ICP after any other method, a trained
surrogate included (``minireg eval --refine``; not in the paper).

Open3D is optional (``pip install "minireg[baselines]"``, i.e. ``open3d-cpu``; on Debian/Ubuntu its
import also needs ``apt-get install libusb-1.0-0``). Without it this module still imports, calling a
baseline raises an ``ImportError`` that says so, and ``classical_methods(missing_ok=True)`` returns
an empty dict so the learned models can still be evaluated.

Determinism: ``o3d.utility.random.seed(config.seed)`` is called before every global registration.
ICP and FGR are then repeatable; RANSAC runs its hypotheses on several threads and can still pick
a slightly different winner from run to run (measured: see ``docs/metrics.md``).
"""

import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from .cloud_cache import CloudCache
from .methods import RegistrationMethod

try:  # Open3D's import fails with ImportError, or OSError when libusb-1.0 is missing.
    import open3d as o3d
    # FGR warns "Not enough correspondences" whenever a match fails, which is a result here, not a
    # fault; errors still print.
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    _O3D_ERROR = None
except (ImportError, OSError) as _err:  # pragma: no cover - depends on the environment
    o3d = None
    _O3D_ERROR = _err

#: How many model clouds a :class:`ClassicalMethod` keeps prepared between calls.
MODEL_CACHE_SIZE = 8
METHOD_NAMES = ("ICP", "ICP (point-to-plane)", "FGR", "FGR + ICP", "RANSAC", "RANSAC + ICP")


def open3d_available():
    """True when ``import open3d`` works here."""
    return o3d is not None


def _require_open3d():
    if o3d is None:
        raise ImportError(
            "the classical baselines need Open3D: pip install \"minireg[baselines]\" (or "
            "pip install open3d-cpu); on Debian/Ubuntu its import also needs the system library "
            f"libusb-1.0-0 (apt-get install libusb-1.0-0). Import error was: {_O3D_ERROR!r}")


@dataclass(frozen=True)
class BaselineConfig:
    """Parameters of the classical baselines, in metres.

    The defaults are what :func:`minireg.baseline_tuning.tune_baselines` (:data:`TUNING_STAGES`) chose on 60 validation
    pairs of minireg-synth (a separate render; ``tests/benchmarks/tune_baselines.py``, scores in
    ``docs/metrics.md``): 4 mm voxels, normals 1.5 cm, FPFH 5 cm, inlier gate 1 cm, refinement
    gate 10 cm, ICP gate 20 cm (the known setting -- no voxels, normals 1.5 cm, FPFH 4 cm,
    7.5 mm gate -- scored lower there).

    Attributes:
        voxel_size: voxel down-sampling before features / ICP; 0 keeps every point.
        normal_radius: radius of the normal estimation neighbourhood.
        normal_max_nn: at most this many neighbours for a normal.
        orient_normals: source normals towards the camera (-z), model normals outwards.
        feature_radius: radius of the FPFH neighbourhood.
        feature_max_nn: at most this many neighbours for FPFH.
        inlier_gate: max correspondence distance of RANSAC / FGR (their inlier threshold).
        icp_max_dist: max correspondence distance of ICP started from the identity.
        refine_max_dist: max correspondence distance of the ICP refinement after FGR / RANSAC.
        icp_max_iter: ICP iterations.
        ransac_max_iter: RANSAC hypotheses.
        ransac_confidence: RANSAC early-stop confidence.
        edge_length_check: RANSAC's edge-length consistency ratio (0.9 = edges agree to 10%).
        mutual_filter: RANSAC keeps only mutual nearest-neighbour feature matches.
        fgr_iterations: FGR's graduated non-convexity iterations.
        seed: Open3D's random seed, set before each global registration.
    """

    voxel_size: float = 0.004
    normal_radius: float = 0.015
    normal_max_nn: int = 30
    orient_normals: bool = True
    feature_radius: float = 0.05
    feature_max_nn: int = 100
    inlier_gate: float = 0.01
    icp_max_dist: float = 0.2
    refine_max_dist: float = 0.1
    icp_max_iter: int = 50
    ransac_max_iter: int = 100_000
    ransac_confidence: float = 0.999
    edge_length_check: float = 0.9
    mutual_filter: bool = False
    fgr_iterations: int = 64
    seed: int = 0


def _to_cloud(points, name, config):
    """``(N, 3)`` tensor -> Open3D cloud (float64), down-sampled, with normals.

    With ``config.orient_normals`` the source's normals are turned towards the camera side
    (``-z``: a source keeps the camera's axes, only centred) and the model's away from its
    centroid (outwards for roughly convex shapes); FPFH depends on the normals' signs.
    """
    if not isinstance(points, torch.Tensor) or points.dim() != 2 or points.shape[-1] != 3:
        shape = tuple(points.shape) if hasattr(points, "shape") else type(points).__name__
        raise ValueError(f"classical baseline: '{name}' must be an (N, 3) tensor, got {shape}")
    pts = points.detach().cpu().double().numpy()
    if not np.isfinite(pts).all():
        raise ValueError(f"classical baseline: '{name}' has non-finite points")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if config.voxel_size > 0:
        cloud = cloud.voxel_down_sample(config.voxel_size)
    cloud.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius,
                                             max_nn=config.normal_max_nn))
    if config.orient_normals and name == "source":
        cloud.orient_normals_to_align_with_direction(np.array([0.0, 0.0, -1.0]))
    elif config.orient_normals:
        normals = np.asarray(cloud.normals)
        outward = np.asarray(cloud.points) - np.asarray(cloud.points).mean(0)
        normals[(normals * outward).sum(1) < 0] *= -1
        cloud.normals = o3d.utility.Vector3dVector(normals)
    return cloud


def _fpfh(cloud, config):
    return o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=config.feature_radius,
                                                    max_nn=config.feature_max_nn))


def _icp(source, model, init, max_dist, point_to_plane, config):
    reg = o3d.pipelines.registration
    estimation = (reg.TransformationEstimationPointToPlane() if point_to_plane
                  else reg.TransformationEstimationPointToPoint())
    result = reg.registration_icp(
        source, model, max_dist, init, estimation,
        reg.ICPConvergenceCriteria(max_iteration=config.icp_max_iter))
    return result.transformation


def _ransac(source, model, model_fpfh, config):
    reg = o3d.pipelines.registration
    gate = config.inlier_gate
    result = reg.registration_ransac_based_on_feature_matching(
        source, model, _fpfh(source, config), model_fpfh, config.mutual_filter, gate,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(config.edge_length_check),
         reg.CorrespondenceCheckerBasedOnDistance(gate)],
        reg.RANSACConvergenceCriteria(config.ransac_max_iter, config.ransac_confidence))
    return result.transformation


def _fgr(source, model, model_fpfh, config):
    reg = o3d.pipelines.registration
    option = reg.FastGlobalRegistrationOption(  # absolute scale: the gate is in metres
        use_absolute_scale=True, maximum_correspondence_distance=config.inlier_gate,
        iteration_number=config.fgr_iterations)
    result = reg.registration_fgr_based_on_feature_matching(
        source, model, _fpfh(source, config), model_fpfh, option)
    return result.transformation


@dataclass(frozen=True)
class ClassicalMethod(RegistrationMethod):
    """One classical baseline as a :class:`~minireg.methods.RegistrationMethod`.

    It takes stacks (looped pair by pair) but has no ``batched`` flag: the harness times it per
    pair (latency). Like :class:`~minireg.inference.Registrar`, it keeps what it computes from a
    model cloud alone (down-sampled cloud, normals, FPFH) for the last :data:`MODEL_CACHE_SIZE`
    objects: a known object's model is the same cloud for every scan of it.

    Attributes:
        name: display name (a Table 1 row).
        global_step: ``None`` (start from the identity), ``"fgr"``, ``"ransac"``, or any other
            registration method whose pose ICP then refines (:func:`refined`).
        icp: ``None`` (no ICP), ``"point"`` (point-to-point) or ``"plane"`` (point-to-plane).
        config: :class:`BaselineConfig`.
    """

    name: str
    global_step: "str | RegistrationMethod | None"
    icp: str | None
    config: BaselineConfig = field(default_factory=BaselineConfig)
    _model_clouds: CloudCache = field(default_factory=lambda: CloudCache(MODEL_CACHE_SIZE),
                                      init=False, repr=False, compare=False)

    def _prepared_model(self, model):
        """``(cloud, fpfh)`` of ``model (M, 3)`` (fpfh ``None`` without a global step), cached."""
        if not isinstance(model, torch.Tensor):
            _to_cloud(model, "model", self.config)  # raises the error that names it
        return self._model_clouds.get(model, self._prepare_model)

    def _prepare_model(self, model):
        cloud = _to_cloud(model, "model", self.config)
        needs_fpfh = self.global_step in ("fgr", "ransac")
        return cloud, _fpfh(cloud, self.config) if needs_fpfh else None

    def __call__(self, source, model):
        """Register ``source`` onto ``model`` (the convention of
        :class:`~minireg.methods.RegistrationMethod`).

        Args:
            source: ``(N, 3)`` centred source cloud, metres (or ``(B, N, 3)``: looped).
            model: ``(M, 3)`` model cloud, metres (or ``(B, M, 3)``).
        Returns:
            ``(4, 4)`` (or ``(B, 4, 4)``) float32 ``T_model_from_source`` on ``source``'s device.
        """
        _require_open3d()
        if source.dim() == 3:
            return torch.stack([self(s, m) for s, m in zip(source, model, strict=True)])
        cfg = self.config
        src = _to_cloud(source, "source", cfg)
        mdl, mdl_fpfh = self._prepared_model(model)
        o3d.utility.random.seed(cfg.seed)
        H = np.eye(4)
        if self.global_step == "ransac":
            H = _ransac(src, mdl, mdl_fpfh, cfg)
        elif self.global_step == "fgr":
            H = _fgr(src, mdl, mdl_fpfh, cfg)
        elif callable(self.global_step):
            pose = torch.as_tensor(self.global_step(source, model))  # a tensor, or array-like
            H = np.asarray(pose.detach().cpu(), dtype=np.float64)
        elif self.global_step is not None:
            raise ValueError(f"{self.name}: unknown global_step {self.global_step!r}")
        if self.icp is not None:
            max_dist = cfg.icp_max_dist if self.global_step is None else cfg.refine_max_dist
            H = _icp(src, mdl, H, max_dist, self.icp == "plane", cfg)
        return torch.tensor(np.asarray(H), dtype=torch.float32, device=source.device)


def refined(method, name, icp="plane", config=None):
    """``method`` (any :class:`~minireg.methods.RegistrationMethod`, a trained surrogate's
    :class:`~minireg.inference.Registrar` say) followed by ICP from its pose, as ``"RANSAC + ICP"``
    refines RANSAC's: a :class:`ClassicalMethod` named ``name`` whose global step is ``method``,
    with the refinement gate ``config.refine_max_dist``. Not a row of the paper: it tells how much
    of a learned method's error is precision that a local refinement recovers
    (``tests/benchmarks/bench_refine.py``).

    Args:
        icp: ``"plane"`` (point-to-plane, the default, as the "+ ICP" rows) or ``"point"``.
    Raises:
        TypeError: ``method`` is not callable. ValueError: another ``icp``.
    """
    if not callable(method):
        raise TypeError(f"refined: 'method' must be a registration method (callable), got "
                        f"{type(method).__name__}")
    if icp not in ("plane", "point"):
        raise ValueError(f"refined: 'icp' must be 'plane' or 'point', got {icp!r}")
    return ClassicalMethod(name, method, icp, config or BaselineConfig())


def classical_methods(config=None, missing_ok=False):
    """The six classical rows of Table 1, as ``{name: method}`` in the paper's order.

    Args:
        config: :class:`BaselineConfig` (default: the tuned defaults).
        missing_ok: when Open3D is not importable, return ``{}`` (with a warning) instead of
            raising the ``ImportError`` that explains how to install it.
    Returns:
        ``dict[str, ClassicalMethod]``.
    """
    if o3d is None:
        if not missing_ok:
            _require_open3d()
        warnings.warn(f"Open3D is not available ({_O3D_ERROR!r}); no classical baselines",
                      stacklevel=2)
        return {}
    config = config or BaselineConfig()
    spec = {"ICP": (None, "point"), "ICP (point-to-plane)": (None, "plane"),
            "FGR": ("fgr", None), "FGR + ICP": ("fgr", "plane"),
            "RANSAC": ("ransac", None), "RANSAC + ICP": ("ransac", "plane")}
    return {name: ClassicalMethod(name, *spec[name], config) for name in METHOD_NAMES}


# The search behind BaselineConfig's defaults (minireg.baseline_tuning.tune_baselines runs it): stages
# run in order, each from the previous best.
TUNING_STAGES = (
    ({"voxel_size": (0.0, 0.004), "normal_radius": (0.01, 0.015, 0.02),
      "feature_radius": (0.03, 0.04, 0.05)}, ("RANSAC + ICP", "FGR + ICP")),
    ({"inlier_gate": (0.0075, 0.01, 0.015), "refine_max_dist": (0.01, 0.02, 0.03, 0.05, 0.1)},
     ("RANSAC + ICP", "FGR + ICP")),
    ({"icp_max_dist": (0.01, 0.02, 0.05, 0.1, 0.2)}, ("ICP", "ICP (point-to-plane)")),
)
