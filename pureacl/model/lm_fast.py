"""Fused C++ kernels for the inference LM, its covariance and the basin grid, with PyTorch as fallback.

One kernel call runs a whole LM level (all iterations, every sample: :func:`optimize_level`),
the Gauss-Newton sums of :func:`pureacl.model.optimizer.covariance` (:func:`system`) or the
whole pose grid of the basin search (:func:`grid_costs`). The maths is that of the PyTorch
functions in :mod:`pureacl.model.optimizer` (``grad_mode='central'`` for the LM), which stay
the reference and the only path that records gradients; ``tests/model/test_lm_fast.py``
checks that both agree.

Backend (``optimizer.backend`` in the model config, :attr:`LMSettings.backend`, or
``$PUREACL_LM_BACKEND`` where the setting is ``auto``):

- ``auto``: the kernels where they build and apply, else the PyTorch path;
- ``cpp``: the kernels, and an error if they cannot be built;
- ``torch``: always the PyTorch path.

The kernels apply only without gradient recording (``torch.no_grad`` / ``inference_mode``),
to CPU float32/float64 tensors and the ``l2``, ``cauchy`` and ``huber`` costs. They are
compiled on first use with ``torch.utils.cpp_extension`` (g++ and ninja, about a minute, once)
into ``$PUREACL_EXT_DIR`` or ``~/.cache/pureacl/torch_ext``; ``python -c "from pureacl.model
import lm_fast; lm_fast.extension(required=True)"`` builds them ahead of time. A failed build
logs one warning and falls back to PyTorch.
"""

from __future__ import annotations

import contextlib
import logging
import os
import platform
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from .optimizer import LevelProblem, LMSettings

log = logging.getLogger(__name__)

SOURCES = [Path(__file__).resolve().parent / "csrc" / name for name in ("lm_kernels.cpp", "unet_kernels.cpp")]
BACKENDS = ("auto", "cpp", "torch")
ROBUST = {"l2": 0, "cauchy": 1, "huber": 2}
_lock = threading.Lock()
_state: dict[str, Any] = {"module": None, "error": None}


# vector instruction sets by torch's CPU capability (the build folder is per capability)
ARCH_FLAGS = {"AVX2": ["-mavx2", "-mfma"], "AVX512": ["-mavx2", "-mfma", "-mavx512f", "-mavx512dq", "-mavx512vl"]}


def cpu_capability() -> str:
    try:
        return str(torch.backends.cpu.get_cpu_capability())
    except Exception:  # older torch
        return "DEFAULT"


def build_dir() -> Path:
    """Where the extension is compiled: ``$PUREACL_EXT_DIR`` or ``~/.cache/pureacl/torch_ext``,
    one folder per torch version, Python version, machine and CPU capability."""
    root = Path(os.environ.get("PUREACL_EXT_DIR", Path.home() / ".cache" / "pureacl" / "torch_ext"))
    tag = (f"torch{torch.__version__.replace('+', '_')}-py{sys.version_info[0]}{sys.version_info[1]}-"
           f"{platform.machine()}-{cpu_capability()}")
    return root / tag


@contextlib.contextmanager
def build_guard(out: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``out/.pureacl_build.lock`` while the extension is loaded or
    built, and clear a stale ``torch.utils.cpp_extension`` baton (``out/lock``) under it.

    torch's baton is a plain file that a killed build leaves behind, after which every later load
    waits for it forever. The ``flock`` is released by the kernel when its process dies, so a baton
    found while holding it belongs to no running build of ours and is removed (one warning).
    Where ``fcntl`` does not exist (Windows), torch's baton alone guards the build.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(out / ".pureacl_build.lock", "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            baton = out / "lock"
            if baton.exists():
                log.warning("removing a stale C++ build lock left by a killed build: %s", baton)
                baton.unlink(missing_ok=True)
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def extension(required: bool = False):
    """The compiled kernels module (built on first call), or None where it cannot be built
    (one warning; ``required``: raise instead)."""
    with _lock:
        if _state["module"] is None and _state["error"] is None:
            try:
                from torch.utils.cpp_extension import load

                out = build_dir()
                out.mkdir(parents=True, exist_ok=True)
                log.info("loading the LM C++ kernels from %s (the first build takes about a minute)", out)
                # -fno-math-errno: sqrt without its errno branch, so that loops with it vectorise
                flags = ["-O3", "-fopenmp-simd", "-fno-math-errno", *ARCH_FLAGS.get(cpu_capability(), [])]
                with build_guard(out):
                    _state["module"] = load("pureacl_lm_kernels", [str(p) for p in SOURCES], extra_cflags=flags,
                                            build_directory=str(out), verbose=False)
            except Exception as e:  # no compiler, no ninja, no Python headers, ...
                _state["error"] = e
                log.warning("LM C++ kernels unavailable, using the PyTorch path: %s", str(e).splitlines()[0]
                            if str(e) else type(e).__name__)
        if _state["module"] is None and required:
            raise RuntimeError(f"the LM C++ kernels could not be built: {_state['error']}")
        return _state["module"]


def resolve(backend: str) -> str:
    """``auto``, ``cpp`` or ``torch`` after the ``$PUREACL_LM_BACKEND`` override of ``auto``."""
    if backend == "auto":
        backend = os.environ.get("PUREACL_LM_BACKEND", "auto")
    if backend not in BACKENDS:
        raise ValueError(f"unknown LM backend {backend!r} ({', '.join(BACKENDS)})")
    return backend


def kernels_for_maps(maps: torch.Tensor, backend: str):
    """The kernels module where they apply to satellite maps ``maps`` (no gradient recording, CPU,
    float32/64) under ``backend``, else None (use PyTorch)."""
    backend = resolve(backend)
    if backend == "torch" or torch.is_grad_enabled():
        return None
    if maps.device.type != "cpu" or maps.dtype not in (torch.float32, torch.float64):
        return None
    return extension(required=backend == "cpp")


def kernels_for(problem: LevelProblem, st: LMSettings, lm: bool = True):
    """The kernels module where they apply to ``problem`` under ``st`` (``lm``: the LM and
    covariance, which need ``grad_mode='central'``), else None (use PyTorch)."""
    if st.robust not in ROBUST or (lm and problem.sat.grad_mode != "central"):
        return None
    return kernels_for_maps(problem.sat.maps, st.backend)


def sat_maps(mod, feat: torch.Tensor, V: torch.Tensor, O: torch.Tensor) -> torch.Tensor:
    """The ``grad_mode='central'`` maps of :func:`pureacl.model.optimizer.make_sat_level` in one
    pass -> ``[B, 3 D + 1, h, w]`` in channels-last memory (the kernels' layout)."""
    return mod.sat_level(feat, V, O).permute(0, 3, 1, 2)


def _args(problem: LevelProblem) -> tuple:
    sat = problem.sat
    maps = sat.maps  # any layout: the kernels read channels-last (a copy where it is not)
    dt, B = maps.dtype, maps.shape[0]
    cam = sat.camera.data.to(dt).expand(B, 7).contiguous()
    wg = (problem.w_grd.to(dt) * problem.valid).contiguous()
    return maps, sat.dim, problem.p3D_body.to(dt).contiguous(), problem.f_grd.to(dt).contiguous(), wg, cam


def optimize_level(mod, problem: LevelProblem, T: torch.Tensor, iterations: int, lam: torch.Tensor | float,
                   st: LMSettings) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`pureacl.model.optimizer.optimize_level` in one kernel call -> poses ``[B, 3]``,
    iterations ``[B]``, converged ``[B]``."""
    args = _args(problem)
    T_out, its, conv = mod.lm_level(*args, T.to(args[0].dtype), int(iterations), float(lam), ROBUST[st.robust],
                                    float(st.robust_scale), int(st.min_points), bool(st.early_stop),
                                    float(st.tol_translation), float(st.tol_yaw), st.robust in ("cauchy", "l2"))
    return T_out.to(T.dtype), its, conv


def system(mod, problem: LevelProblem, T: torch.Tensor, st: LMSettings
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Undamped ``H [B, 3, 3]``, ``g [B, 3]``, ``sum W |r|^2 [B]``, ``sum w rho [B]`` and the number of
    contributing points ``[B]`` at ``T [B, 3]`` (the sums of :func:`~pureacl.model.optimizer.covariance`)."""
    args = _args(problem)
    out = mod.lm_sums(*args, T.to(args[0].dtype), ROBUST[st.robust], float(st.robust_scale)).to(T.dtype)
    return out[:, :9].view(-1, 3, 3), out[:, 9:12], out[:, 12], out[:, 13], out[:, 14].long()


def grid_costs(mod, problem: LevelProblem, poses: torch.Tensor, st: LMSettings,
               shape: tuple[int, int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`pureacl.model.optimizer.grid_costs` in one kernel call -> costs and counts ``[B, G]``
    (``shape``: the product grid the poses are, which the kernel checks and exploits)."""
    args = _args(problem)
    cost, n = mod.grid_costs(*args, poses.to(args[0].dtype), ROBUST[st.robust], float(st.robust_scale),
                             problem.sat.grad_mode != "central", list(shape or ()))
    return cost.to(poses.dtype), n

