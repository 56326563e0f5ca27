"""The vectorised constant-velocity Kalman prior against filterpy's KalmanFilter run point by point."""
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from amfst_cv.tracking.prior import (ConstantVelocityKalman, KalmanPriorConfig, cv_model_matrices, kalman_predict,
                                     kalman_update)

#: float64 batched einsum vs filterpy's dot chain: same maths, different summation order.
ATOL = 1e-9


def filterpy_reference(config, start_xy, measurements_xy, measured):
    """Run one filterpy KalmanFilter per point; returns final states (N, 4), covariances (N, 4, 4) and the
    one-frame-ahead positions after every frame (T, N, 2)."""
    F, H, Q, R = cv_model_matrices(config)
    n = start_xy.shape[0]
    filters = []
    for p in range(n):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.F, kf.H, kf.Q, kf.R = F.copy(), H.copy(), Q.copy(), R.copy()
        kf.x = np.array([[start_xy[p, 0]], [start_xy[p, 1]], [0.0], [0.0]])
        kf.P = np.diag([config.measurement_var_px2] * 2 + [config.initial_velocity_var_px2] * 2)
        filters.append(kf)
    ahead = []
    for t in range(measurements_xy.shape[0]):
        row = []
        for p, kf in enumerate(filters):
            kf.predict()
            if measured[t, p]:
                kf.update(measurements_xy[t, p].reshape(2, 1))
            row.append((H @ F @ kf.x).ravel())
        ahead.append(row)
    x = np.stack([kf.x.ravel() for kf in filters])
    P = np.stack([kf.P for kf in filters])
    return x, P, np.array(ahead)


def scene(n=7, t=25, seed=3):
    rng = np.random.default_rng(seed)
    start = rng.uniform(0, 100, (n, 2))
    velocity = rng.normal(0, 2, (n, 2))
    truth = start[None] + velocity[None] * np.arange(1, t + 1)[:, None, None]
    z = truth + rng.normal(0, 0.5, truth.shape)
    measured = rng.random((t, n)) > 0.3
    measured[10:16, :3] = False  # a few points hidden for six frames
    return start.astype(np.float32), z.astype(np.float32), measured, truth


@pytest.mark.parametrize("config", [KalmanPriorConfig(),
                                    KalmanPriorConfig(process_var_px2=0.7, measurement_var_px2=2.0,
                                                      initial_velocity_var_px2=9.0, velocity_decay=0.9)])
def test_vectorised_equals_filterpy_per_point(config):
    start, z, measured, _ = scene()
    x_ref, P_ref, ahead_ref = filterpy_reference(config, start.astype(np.float64), z.astype(np.float64), measured)
    prior = ConstantVelocityKalman(config)
    prior.start(start)
    ahead = []
    for t in range(z.shape[0]):
        prior.predict()
        prior.update(z[t], measured[t])
        ahead.append(np.einsum("ij,nj->ni", prior.H @ prior.F, prior.state[0]))
    x, P = prior.state
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=ATOL)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=ATOL)
    np.testing.assert_allclose(np.array(ahead), ahead_ref, rtol=0, atol=ATOL)
    np.testing.assert_allclose(prior.next_positions_xy(), ahead_ref[-1], atol=1e-4)  # float32 output


def test_model_matrices_interleaved_order():
    F, H, Q, R = cv_model_matrices(KalmanPriorConfig(process_var_px2=2.0, measurement_var_px2=0.5))
    # [x, y, vx, vy]: x couples to vx (0.5 dt^3 q), not to vy
    assert Q[0, 2] == pytest.approx(1.0) and Q[0, 3] == 0.0 and Q[2, 2] == pytest.approx(2.0)
    assert Q[0, 0] == pytest.approx(0.5)
    np.testing.assert_array_equal(H @ F, [[1, 0, 1, 0], [0, 1, 0, 1]])
    np.testing.assert_array_equal(R, 0.5 * np.eye(2))


def test_hidden_point_coasts_at_constant_velocity():
    start, z, measured, truth = scene(n=4, t=30, seed=1)
    measured[:] = True
    measured[20:, 0] = False  # point 0 hidden for the last ten frames
    prior = ConstantVelocityKalman()
    prior.start(start)
    for t in range(30):
        prior.predict()
        prior.update(z[t], measured[t])
    # after 20 noisy measurements the velocity is known well; ten frames of coasting stay within 1.5 px
    assert np.linalg.norm(prior.positions_xy()[0] - truth[-1, 0]) < 1.5
    # held position (the last measurement) is far off: the point moved ~10 frames * |v|
    assert np.linalg.norm(z[19, 0] - truth[-1, 0]) > 5.0


def test_batched_functions_do_not_modify_inputs():
    F, H, Q, R = cv_model_matrices(KalmanPriorConfig())
    x = np.ones((3, 4))
    P = np.broadcast_to(np.eye(4), (3, 4, 4)).copy()
    x0, P0 = x.copy(), P.copy()
    kalman_predict(x, P, F, Q)
    kalman_update(x, P, np.zeros((3, 2)), H, R)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(P, P0)


@pytest.mark.parametrize("field, value, match", [("process_var_px2", 0.0, "process_var_px2"),
                                                 ("velocity_decay", 1.5, "velocity_decay"),
                                                 ("measurement_var_px2", -1.0, "measurement_var_px2")])
def test_bad_config(field, value, match):
    with pytest.raises(ValueError, match=match):
        KalmanPriorConfig(**{field: value})


def test_bad_calls():
    prior = ConstantVelocityKalman()
    with pytest.raises(RuntimeError, match="start"):
        prior.predict()
    prior.start(np.zeros((3, 2), np.float32))
    with pytest.raises(ValueError, match="measured"):
        prior.update(np.zeros((3, 2), np.float32), np.ones(3, int))
    with pytest.raises(ValueError, match="positions_xy"):
        prior.update(np.zeros((4, 2), np.float32), np.ones(4, bool))
    with pytest.raises(TypeError, match="KalmanPriorConfig"):
        ConstantVelocityKalman({"process_var_px2": 1.0})
