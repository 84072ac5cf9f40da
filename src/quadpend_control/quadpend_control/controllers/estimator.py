"""State estimators of the MPC outer loop: Kalman filter on the hover model (Eqs. 21-22) and a perfect one.

Both map the 16-element measurement (layout of ``quadpend_sim.physics.dynamics.StateIndex``) to the planar MPC state
``[x, z, θ1, θ2, ẋ, ż, θ̇1, θ̇2]``. By default the filter runs once per MPC step (dt_mpc = 0.1 s), so its model is
exactly the discrete model the MPC predicts with (paper §3.1: "a Kalman filter for the prediction of the states").
``kalman.rate: tick`` runs it on every measurement instead, on the same hover model discretised at tick_s: with
noisy sensors it then averages the 10 samples of each MPC step instead of reading one. ``kalman.model_input:
measured_attitude`` drives the time update with the measured pitch instead of the commanded one: the planar
model takes the attitude as an instant input, while the inner loop reaches a commanded pitch only after some
0.1 s, so the commanded input is itself a model error. The attitude sensor's noise then enters Eq. 21 as input
noise, ``Q = diag(q²) + B_d diag(σ_u²) B_d'`` (``kalman.input_noise_std``).
"""

import importlib
import importlib.util
import sys
import threading
import types

import numpy as np

from quadpend_control.settings import PLANAR_INDICES, KalmanSettings
from quadpend_sim.errors import ConfigError, InputError
from quadpend_sim.physics.dynamics import PLANAR_STATE_SIZE


def _filterpy_kalman_filter() -> type:
    """filterpy's ``KalmanFilter`` class, loaded without the rest of filterpy.

    filterpy's package ``__init__`` imports all of its subpackages: ``filterpy.stats`` imports scipy.stats and
    ``discrete_bayes`` scipy.ndimage, about 0.75 s of a process start. ``kalman_filter.py`` itself needs only
    ``filterpy.common`` and ``filterpy.stats.logpdf``, which it calls only when its likelihood is read. So the
    module is executed under its own name with a stand-in parent package and a ``logpdf`` that imports the real
    one on first call. The module and ``filterpy.common`` stay in ``sys.modules``: a later ``import filterpy``
    reuses them, so the class is filterpy's own (pickling and ``isinstance`` agree); the stand-ins are removed.
    Reading a filter's likelihood or ``repr`` then imports ``filterpy.stats`` (scipy.stats) at that moment, and
    after a full ``import filterpy`` the module is not an attribute of ``filterpy.kalman`` (its names are).
    """
    with _FILTERPY_LOAD:  # the stand-ins are process-wide for the moment of the load
        return _load_filterpy_kalman_filter()


_FILTERPY_LOAD = threading.Lock()


def _load_filterpy_kalman_filter() -> type:
    name = "filterpy.kalman.kalman_filter"
    if name in sys.modules:
        return sys.modules[name].KalmanFilter
    if "filterpy" in sys.modules or "filterpy.stats" in sys.modules:  # filterpy is (being) imported: use it
        return importlib.import_module(name).KalmanFilter
    package = importlib.util.find_spec("filterpy")
    if package is None or package.submodule_search_locations is None:
        raise ImportError("filterpy is not installed: make setup installs it (ros2_ws/constraints.txt)")
    root = list(package.submodule_search_locations)
    parent = types.ModuleType("filterpy")
    parent.__path__ = root
    stats = types.ModuleType("filterpy.stats")

    def logpdf(*args, **kwargs):
        from filterpy.stats import logpdf as filterpy_logpdf

        return filterpy_logpdf(*args, **kwargs)

    stats.logpdf = logpdf
    stand_ins = {"filterpy": parent, "filterpy.stats": stats}
    sys.modules.update(stand_ins)
    try:
        spec = importlib.util.spec_from_file_location(name, f"{root[0]}/kalman/kalman_filter.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
    finally:
        for stand_in_name, stand_in in stand_ins.items():
            if sys.modules.get(stand_in_name) is stand_in:
                del sys.modules[stand_in_name]
    return module.KalmanFilter


def _check_measurement(measurement: np.ndarray) -> None:
    if measurement.shape != (16,) or not np.isfinite(measurement).all():
        raise InputError(
            f"measurement must be 16 finite floats, got shape {measurement.shape}: {measurement!r}"
        )


class PlanarKalmanFilter:
    """Linear Kalman filter (filterpy) on the discrete hover model, run once per MPC step.

    Parameters
    ----------
    a_d, b_d : ndarray, shape (8, 8) and (8, 3)
        Discrete model ``x_{k+1} = A_d x_k + B_d u_k`` (paper Eq. 5), the same the MPC uses; ``u`` is
        ``[U1 - U1_hover, φ_ref, θ_ref]``.
    settings : KalmanSettings

    Notes
    -----
    The first :meth:`step` after construction or :meth:`reset` initialises the estimate from the measured
    channels (unmeasured ones 0, covariance ``diag(initial_std²)``); every later call does the time update
    (Eq. 21) with the input applied during the elapsed MPC step, then the measurement update (Eq. 22).
    """

    def __init__(self, a_d: np.ndarray, b_d: np.ndarray, settings: KalmanSettings) -> None:
        a_d = np.asarray(a_d, dtype=float)
        b_d = np.asarray(b_d, dtype=float)
        if a_d.shape != (PLANAR_STATE_SIZE, PLANAR_STATE_SIZE) or b_d.shape[0] != PLANAR_STATE_SIZE:
            raise ConfigError(f"Kalman model must be A (8, 8) and B (8, m), got {a_d.shape} and {b_d.shape}")
        # loaded here, not at module level: a run with the perfect estimator does not need filterpy
        kalman_filter_class = _filterpy_kalman_filter()

        self.settings = settings
        n_z = len(settings.measured_indices)
        self._measured = np.array(settings.measured_indices, dtype=int)
        planar_rows = [PLANAR_INDICES.index(i) for i in settings.measured_indices]
        h = np.zeros((n_z, PLANAR_STATE_SIZE))
        h[np.arange(n_z), planar_rows] = 1.0
        self._planar_rows = np.array(planar_rows, dtype=int)
        self._kf = kalman_filter_class(dim_x=PLANAR_STATE_SIZE, dim_z=n_z, dim_u=b_d.shape[1])
        self._kf.F = a_d.copy()
        self._kf.B = b_d.copy()
        self._kf.H = h
        # white process noise on the states plus white noise on the held input, carried through B_d
        self._kf.Q = (np.diag(np.square(settings.process_noise_std))
                      + b_d @ np.diag(np.square(settings.input_noise_std)) @ b_d.T)
        self._kf.R = np.diag(np.square(settings.measurement_noise_std))
        self._p0 = np.diag(np.square(settings.initial_std))
        self._n_u = b_d.shape[1]
        self._initialised = False
        self.nis = 0.0
        self.innovation = np.zeros(n_z)

    @property
    def runs_every_tick(self) -> bool:
        """Whether the outer loop calls :meth:`step` on every tick (``rate: tick``) or on its solve ticks only."""
        return self.settings.rate == "tick"

    def model_input(self, commanded: np.ndarray, measurement: np.ndarray) -> np.ndarray:
        """Input ``[ΔU1, φ, θ]`` of the next time update: ``commanded``, or with ``measured_attitude`` its ΔU1
        and the measured roll and pitch (indices 3, 4 of the 16-element ``measurement``)."""
        if self.settings.model_input == "command":
            return commanded
        return np.array([commanded[0], measurement[3], measurement[4]])

    def reset(self) -> None:
        """Forget the estimate; the next :meth:`step` re-initialises from its measurement."""
        self._initialised = False
        self.nis = 0.0
        self.innovation = np.zeros(len(self._measured))

    def step(self, measurement: np.ndarray, applied_input: np.ndarray) -> np.ndarray:
        """Advance one MPC step and return the planar estimate.

        Parameters
        ----------
        measurement : ndarray, shape (16,)
            Sensor output at this MPC step (StateIndex layout); only ``measured_indices`` are read.
        applied_input : ndarray, shape (3,)
            Input held over the elapsed MPC step, ``[ΔU1 (N), φ_ref (rad), θ_ref (rad)]``.

        Returns
        -------
        ndarray, shape (8,)
            Posterior estimate (a copy).
        """
        measurement = np.asarray(measurement, dtype=float)
        _check_measurement(measurement)
        y = measurement[self._measured]
        kf = self._kf
        if not self._initialised:
            x0 = np.zeros((PLANAR_STATE_SIZE, 1))
            x0[self._planar_rows, 0] = y
            kf.x = x0
            kf.P = self._p0.copy()
            self._initialised = True
            self.nis = 0.0
            self.innovation = np.zeros(len(y))
            return x0[:, 0].copy()
        # filterpy keeps x as a column: u must be a column too, or dot(B, u) broadcasts to (8, 8).
        kf.predict(u=np.asarray(applied_input, dtype=float).reshape(self._n_u, 1))
        kf.update(y.reshape(-1, 1))
        innovation = kf.y[:, 0]
        self.innovation = innovation.copy()
        # normalised innovation squared ν' S⁻¹ ν: χ²(len(y)) distributed when the filter is consistent
        self.nis = float(innovation @ kf.SI @ innovation)
        return kf.x[:, 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Posterior covariance P_k (8, 8), a copy."""
        return self._kf.P.copy()

    @property
    def model(self) -> tuple[np.ndarray, np.ndarray]:
        """The time update's (A_d, B_d) of Eq. 21, copies."""
        return self._kf.F.copy(), self._kf.B.copy()


class PerfectEstimator:
    """Returns the planar state read straight from the measurement (exact when the sensors are noise-free)."""

    def __init__(self) -> None:
        self.nis = 0.0
        self._rows = np.array(PLANAR_INDICES, dtype=int)

    runs_every_tick = False

    def model_input(self, commanded: np.ndarray, measurement: np.ndarray) -> np.ndarray:
        """``commanded`` (unused by :meth:`step`); present for the common estimator interface."""
        return commanded

    def reset(self) -> None:
        """Nothing to forget; present for the common estimator interface."""

    def step(self, measurement: np.ndarray, applied_input: np.ndarray) -> np.ndarray:
        """Return ``measurement[PLANAR_INDICES]``; ``applied_input`` is unused."""
        measurement = np.asarray(measurement, dtype=float)
        _check_measurement(measurement)
        return measurement[self._rows]
