"""Constant-velocity Kalman motion prior for tracked points, vectorised over points (SPEC 4.7).

Each point ``p`` carries a state ``s = [x, y, vx, vy]`` (pixels and pixels per
frame) with covariance ``P`` (4 x 4), and follows the discrete constant-velocity
model with white acceleration noise (Bar-Shalom 2001, p. 274)::

    s_t = F s_{t-1} + w,    w ~ N(0, Q)          F = [[1, 0, 1, 0],
    z_t = H s_t + v,        v ~ N(0, R)               [0, 1, 0, 1],
                                                      [0, 0, d, 0],
                                                      [0, 0, 0, d]]

with ``H = [I_2 | 0]``, ``R = r I_2`` (the tracker's position noise) and ``Q``
from :func:`filterpy.common.Q_discrete_white_noise` (``dim=2``, ``block_size=2``,
interleaved order ``[x, y, vx, vy]``) scaled by the acceleration variance
``q``. ``d`` is a per-frame velocity decay (``d = 1`` is pure constant
velocity; ``d < 1`` lets a long-hidden point's extrapolation come to rest).

The equations are filterpy's :class:`filterpy.kalman.KalmanFilter` ones,
applied to all ``N`` points at once with ``numpy.einsum`` (no Python loop over
points):

* predict: ``s = F s``, ``P = F P F^T + Q``;
* update (only points with a measurement): ``y = z - H s``,
  ``S = H P H^T + R``, ``K = P H^T S^{-1}``, ``s = s + K y``,
  ``P = (I - K H) P (I - K H)^T + K R K^T`` (Joseph form, as filterpy).

In the tracker the prior is updated with every visible point's tracked
position; a point that is occluded is not updated (it coasts on its
predicted state), and its predicted position at the next frame seeds the flow's
initial guess, so that when it reappears the back-checks start where the point
has probably gone rather than where it was hidden.

References
----------
Y. Bar-Shalom, X. R. Li, T. Kirubarajan, "Estimation with Applications to
Tracking and Navigation", Wiley 2001. R. Labbe, "Kalman and Bayesian Filters in
Python" (filterpy).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..config import Config, check_positive
from ..errors import MissingDependencyError

__all__ = ["KalmanPriorConfig", "ConstantVelocityKalman", "cv_model_matrices", "kalman_predict", "kalman_update"]

#: State size (x, y, vx, vy) and measurement size (x, y).
DIM_X, DIM_Z = 4, 2


@dataclasses.dataclass(frozen=True, kw_only=True)
class KalmanPriorConfig(Config):
    """Noise parameters of the constant-velocity prior.

    Attributes
    ----------
    process_var_px2 : float
        Variance ``q`` of the white acceleration noise, (pixels / frame^2)^2.
        Larger values follow changes of speed faster and trust the
        extrapolation less.
    measurement_var_px2 : float
        Variance ``r`` of a tracked position, pixels^2.
    initial_velocity_var_px2 : float
        Variance of the (zero) initial velocity, (pixels / frame)^2.
    velocity_decay : float
        Factor ``d`` in ``(0, 1]`` applied to the velocity at every predict
        (1 = constant velocity).
    """

    process_var_px2: float = 0.05
    measurement_var_px2: float = 0.25
    initial_velocity_var_px2: float = 4.0
    velocity_decay: float = 1.0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        check_positive(owner, "process_var_px2", self.process_var_px2)
        check_positive(owner, "measurement_var_px2", self.measurement_var_px2)
        check_positive(owner, "initial_velocity_var_px2", self.initial_velocity_var_px2)
        check_positive(owner, "velocity_decay", self.velocity_decay)
        if self.velocity_decay > 1.0:
            raise ValueError(f"{owner}.velocity_decay must be in (0, 1], got {self.velocity_decay!r}")


def cv_model_matrices(config: KalmanPriorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``F, H, Q, R`` of the constant-velocity model, built with filterpy's helper.

    Parameters
    ----------
    config : KalmanPriorConfig

    Returns
    -------
    F : numpy.ndarray, shape (4, 4), float64
        State transition over one frame (state order ``[x, y, vx, vy]``).
    H : numpy.ndarray, shape (2, 4), float64
        Measurement matrix (positions).
    Q : numpy.ndarray, shape (4, 4), float64
        Process noise, pixels^2 (and px^2/frame, px^2/frame^2).
    R : numpy.ndarray, shape (2, 2), float64
        Measurement noise, pixels^2.

    Raises
    ------
    MissingDependencyError
        filterpy is not installed.
    """
    try:
        from filterpy.common import Q_discrete_white_noise
    except ImportError as exc:  # filterpy is a declared dependency; say how to get it
        raise MissingDependencyError("the Kalman motion prior needs filterpy: pip install filterpy") from exc
    d = float(config.velocity_decay)
    F = np.array([[1.0, 0.0, 1.0, 0.0],
                  [0.0, 1.0, 0.0, 1.0],
                  [0.0, 0.0, d, 0.0],
                  [0.0, 0.0, 0.0, d]])
    H = np.array([[1.0, 0.0, 0.0, 0.0],
                  [0.0, 1.0, 0.0, 0.0]])
    # order_by_dim=False interleaves the axes: [x, y, vx, vy], matching F and H.
    Q = np.asarray(Q_discrete_white_noise(dim=2, dt=1.0, var=config.process_var_px2, block_size=2,
                                          order_by_dim=False), np.float64)
    R = np.eye(DIM_Z) * config.measurement_var_px2
    return F, H, Q, R


def kalman_predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched Kalman predict, filterpy's ``x = F x``, ``P = F P F^T + Q`` for every point.

    Parameters
    ----------
    x : numpy.ndarray, shape (N, 4), float64
        States.
    P : numpy.ndarray, shape (N, 4, 4), float64
        Covariances.
    F : numpy.ndarray, shape (4, 4)
    Q : numpy.ndarray, shape (4, 4)

    Returns
    -------
    x, P : numpy.ndarray, shapes (N, 4) and (N, 4, 4), float64
        New arrays (the inputs are not modified).
    """
    x_new = np.einsum("ij,nj->ni", F, x)
    P_new = np.einsum("ij,njk,lk->nil", F, P, F) + Q
    return x_new, P_new


def kalman_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray,
                  R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched Kalman update with filterpy's equations (Joseph-form covariance) for every point.

    Parameters
    ----------
    x : numpy.ndarray, shape (N, 4), float64
    P : numpy.ndarray, shape (N, 4, 4), float64
    z : numpy.ndarray, shape (N, 2), pixels
        Measured positions.
    H : numpy.ndarray, shape (2, 4)
    R : numpy.ndarray, shape (2, 2), pixels^2

    Returns
    -------
    x, P : numpy.ndarray, shapes (N, 4) and (N, 4, 4), float64
        Posterior states and covariances (new arrays).
    """
    y = z.astype(np.float64) - np.einsum("ij,nj->ni", H, x)          # residual, (N, 2)
    PHT = np.einsum("nij,kj->nik", P, H)                              # (N, 4, 2)
    S = np.einsum("ij,njk->nik", H, PHT) + R                          # (N, 2, 2)
    K = np.einsum("nij,njk->nik", PHT, np.linalg.inv(S))              # (N, 4, 2)
    x_new = x + np.einsum("nij,nj->ni", K, y)
    I_KH = np.eye(x.shape[1])[None] - np.einsum("nij,jk->nik", K, H)  # (N, 4, 4)
    P_new = (np.einsum("nij,njk,nlk->nil", I_KH, P, I_KH)
             + np.einsum("nij,jk,nlk->nil", K, R, K))
    return x_new, P_new


class ConstantVelocityKalman:
    """Per-point constant-velocity Kalman filters over ``N`` points, run as one batch.

    Parameters
    ----------
    config : KalmanPriorConfig, optional

    Examples
    --------
    >>> prior = ConstantVelocityKalman()
    >>> prior.start(np.zeros((3, 2), np.float32))
    >>> for t in range(1, 6):
    ...     prior.predict()
    ...     prior.update(np.full((3, 2), 2.0 * t, np.float32), np.ones(3, bool))
    >>> bool(np.all(prior.next_positions_xy() > 10.5))
    True
    """

    def __init__(self, config: KalmanPriorConfig | None = None) -> None:
        if config is None:
            config = KalmanPriorConfig()
        if not isinstance(config, KalmanPriorConfig):
            raise TypeError(f"config must be a KalmanPriorConfig, got {type(config).__name__}")
        self.config = config
        self.F, self.H, self.Q, self.R = cv_model_matrices(config)
        self._x: np.ndarray | None = None
        self._P: np.ndarray | None = None

    @property
    def n_points(self) -> int:
        """Number of filtered points (0 before :meth:`start`)."""
        return 0 if self._x is None else self._x.shape[0]

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the states ``(N, 4)`` and covariances ``(N, 4, 4)``, float64."""
        self._check_started()
        return self._x.copy(), self._P.copy()

    def start(self, positions_xy: np.ndarray) -> None:
        """Start every filter at its position with zero velocity.

        Parameters
        ----------
        positions_xy : numpy.ndarray, shape (N, 2), pixels
        """
        pts = np.asarray(positions_xy, np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"positions_xy must have shape (N, 2), got {pts.shape}")
        n = pts.shape[0]
        self._x = np.zeros((n, DIM_X))
        self._x[:, :2] = pts
        p0 = np.diag([self.config.measurement_var_px2] * 2 + [self.config.initial_velocity_var_px2] * 2)
        self._P = np.broadcast_to(p0, (n, DIM_X, DIM_X)).copy()

    def predict(self) -> None:
        """Advance every point by one frame."""
        self._check_started()
        self._x, self._P = kalman_predict(self._x, self._P, self.F, self.Q)

    def update(self, positions_xy: np.ndarray, measured: np.ndarray) -> None:
        """Correct the points that have a measurement (the visible ones).

        Parameters
        ----------
        positions_xy : numpy.ndarray, shape (N, 2), pixels
            Tracked positions (rows where ``measured`` is False are ignored).
        measured : numpy.ndarray, shape (N,), bool
        """
        self._check_started()
        z = np.asarray(positions_xy)
        m = np.asarray(measured)
        if z.shape != (self.n_points, 2):
            raise ValueError(f"positions_xy must have shape {(self.n_points, 2)}, got {z.shape}")
        if m.shape != (self.n_points,) or m.dtype != bool:
            raise ValueError(f"measured must be a bool array of shape {(self.n_points,)}, got {m.dtype} {m.shape}")
        idx = np.flatnonzero(m)
        if idx.size == 0:
            return
        x_new, P_new = kalman_update(self._x[idx], self._P[idx], z[idx], self.H, self.R)
        self._x[idx] = x_new
        self._P[idx] = P_new

    def positions_xy(self) -> np.ndarray:
        """Current estimated positions, shape (N, 2), float32, pixels."""
        self._check_started()
        return self._x[:, :2].astype(np.float32)

    def next_positions_xy(self) -> np.ndarray:
        """Positions predicted one frame ahead (state unchanged), shape (N, 2), float32, pixels."""
        self._check_started()
        return np.einsum("ij,nj->ni", self.H @ self.F, self._x).astype(np.float32)

    def _check_started(self) -> None:
        if self._x is None:
            raise RuntimeError("call start(positions_xy) first")
