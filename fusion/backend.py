"""Thin wrapper over GTSAM's incremental solvers: full iSAM2 or the incremental fixed-lag smoother.

Each call is one short GTSAM call. A Cholesky failure (``IndeterminantLinearSystem``, seen on
long odometry-only stretches) rebuilds the solver with QR from its own factors and retries.
"""

from __future__ import annotations

import gtsam
import numpy as np

from . import factors as F
from .adapter import frame_key

__all__ = ["Backend", "make_isam2_params"]


def make_isam2_params(conf: dict, factorization: str | None = None) -> gtsam.ISAM2Params:
    """ISAM2Params from the engine's ``isam2`` config."""
    p = gtsam.ISAM2Params()
    thr = gtsam.ISAM2ThresholdMap()
    t = np.broadcast_to(np.asarray(conf["relinearize_threshold"], float), (3,))   # poses: [x, y, yaw] or one number
    thr.insert(("x", np.array(t)))                  # the states enter (nearly) linearly: never relinearised
    for ch in "".join(F.STATE_CHARS.values()):
        thr.insert((ch, np.full(2, conf["state_relinearize_threshold"])))
    p.setRelinearizeThreshold(thr)
    p.relinearizeSkip = conf["relinearize_skip"]
    p.setFactorization(factorization or conf["factorization"])
    p.findUnusedFactorSlots = conf["find_unused_factor_slots"]   # reuse slots of marginalised factors
    return p


class Backend:
    """iSAM2 (``mode="full"``) or ``IncrementalFixedLagSmoother`` (``mode="fixed_lag"``, ``lag_s``)."""

    def __init__(self, conf: dict):
        self.conf = conf
        self.fixed_lag = conf["mode"] == "fixed_lag"
        self.factorization = conf["isam2"]["factorization"]
        self._set_solver(self._make(self.factorization))
        self.max_stamp = -np.inf
        self.fallbacks = 0
        self.updates = 0

    def _set_solver(self, solver) -> None:
        """Use ``solver``, holding a Python handle on its linearisation point.

        pybind11 passes a ``CustomFactor`` callback a C++ ``Values`` by reference only when Python already
        holds a handle on that very object; otherwise it copies it. iSAM2 linearises at its internal
        ``theta_``, so without the handle every Python factor (GPS bias, odometry state, PureACL with map
        offset) copied every variable of the solver on every linearisation: a cost that grew with the graph
        (5x on 1500 frames of a full-mode graph, docs/BENCHMARKS.md "Offline smoothing"). The handle is never
        read; it is dropped with the solver."""
        self._theta = None
        self.solver = solver
        self._theta = solver.getLinearizationPoint()

    def _make(self, factorization: str):
        params = make_isam2_params(self.conf["isam2"], factorization)
        if self.fixed_lag:
            return gtsam.IncrementalFixedLagSmoother(self.conf["lag_s"], params)
        return gtsam.ISAM2(params)

    @property
    def cutoff(self) -> float:
        """Frames stamped before this have been marginalised (fixed-lag mode)."""
        return self.max_stamp - self.conf["lag_s"] if self.fixed_lag else -np.inf

    def alive(self, stamp: float) -> bool:
        """Whether a frame with this stamp can still take factors (a small margin stays clear of the edge)."""
        return stamp > self.cutoff + 1e-6

    def update(self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values,
               stamps: dict[int, float]) -> None:
        """One incremental update; ``stamps`` maps new frame indices to their stamps (the frame's
        sensor-error states in ``values`` share the frame's stamp)."""
        try:
            self._update(self.solver, factors, values, stamps)
        except RuntimeError as err:
            if self.factorization == "QR" or "ndetermin" not in str(err):
                raise
            self._rebuild_qr(factors, values, stamps)
        self.updates += 1
        if stamps:
            self.max_stamp = max(self.max_stamp, max(stamps.values()))

    def _update(self, solver, factors, values, stamps) -> None:
        if self.fixed_lag:
            ts = gtsam.FixedLagSmootherKeyTimestampMap()
            for k in values.keys():
                i = gtsam.Symbol(k).index()
                if i in stamps:
                    ts.insert((k, stamps[i]))
            solver.update(factors, values, ts)
        else:
            solver.update(factors, values)

    def _rebuild_qr(self, factors, values, stamps) -> None:
        """Re-create the solver with QR from the old solver's factors and linearisation point."""
        old = self.solver
        graph = old.getFactors() if self.fixed_lag else old.getFactorsUnsafe()
        lin = old.getLinearizationPoint()
        all_values = gtsam.Values()
        for k in lin.keys():
            if not values.exists(k):
                all_values.insert(k, lin.atPose2(k) if _is_frame(k) else lin.atPoint2(k))
        all_values.insert(values)
        clean = gtsam.NonlinearFactorGraph()
        for i in range(graph.size()):
            if graph.exists(i) and not _is_new(graph.at(i), factors):
                clean.add(graph.at(i))
        clean.push_back(factors)
        old_stamps = {}
        if self.fixed_lag:
            for k, t in old.timestamps().items():
                old_stamps[gtsam.Symbol(k).index()] = t
        old_stamps.update(stamps)
        self.factorization = "QR"
        self._set_solver(self._make("QR"))
        self._update(self.solver, clean, all_values, old_stamps)
        self.fallbacks += 1

    def live_indices(self) -> set[int]:
        """Frame indices that are variables of the solver (fixed lag: not marginalised yet)."""
        return {gtsam.Symbol(k).index() for k in self.solver.getLinearizationPoint().keys() if _is_frame(k)}

    def estimate(self, index: int) -> gtsam.Pose2:
        return self.solver.calculateEstimatePose2(frame_key(index))

    def marginal(self, index: int) -> np.ndarray:
        """[3, 3] tangent-space (body) marginal covariance."""
        return np.asarray(self.solver.marginalCovariance(frame_key(index)))

    def all_estimates(self) -> gtsam.Values:
        return self.solver.calculateEstimate()

    def has(self, key: int) -> bool:
        """Whether ``key`` (any variable) is in the solver."""
        return self.solver.getLinearizationPoint().exists(key)

    def estimate_point(self, key: int) -> np.ndarray:
        """[2] estimate of a Point2 state (sensor error)."""
        return np.asarray(self.solver.calculateEstimatePoint2(key), float)

    def marginal_key(self, key: int) -> np.ndarray:
        """Marginal covariance of any variable (its tangent)."""
        return np.asarray(self.solver.marginalCovariance(key))


def _is_frame(key: int) -> bool:
    return chr(gtsam.Symbol(key).chr()) == "x"


def _is_new(factor, factors: gtsam.NonlinearFactorGraph) -> bool:
    """A failed update may have left the new factors inside the old solver; skip duplicates."""
    for i in range(factors.size()):
        if factors.at(i).equals(factor, 1e-12):
            return True
    return False
