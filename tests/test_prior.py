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


# -- the prior inside the trackers ------------------------------------------------------------------------------
from amfst_cv.tracking import TrackerConfig, make_tracker  # noqa: E402


class GuessRecordingFlow:
    """Fake backend: every point moves ``VELOCITY_XY`` px per frame; during frames 10..17 the points with x < 80
    are covered (their tracks are invalid). Records the initial guesses handed to the forward tracks from frame 0
    (the anchor: every point is tracked from it, so the guess of every point is seen)."""

    name = "recording"
    VELOCITY_XY = np.array([1.5, -0.75], np.float32)

    def __init__(self):
        self.guesses = {}

    def prepare(self, frame):
        return int(frame[0, 0, 0])

    def track(self, src, dst, pts_xy, init_xy=None):
        out = (pts_xy + self.VELOCITY_XY * (dst - src)).astype(np.float32)
        valid = np.ones(len(out), bool)
        if dst > src and 10 <= dst <= 17:
            valid = out[:, 0] >= 80
        if src == 0 and init_xy is not None:
            self.guesses[dst] = init_xy.copy()
        return out, valid


QUERY_XY = np.array([[20, 60], [40, 70], [60, 50], [120, 60], [140, 80]], np.float32)
HIDDEN = np.array([0, 1, 2])


def run_recording(config, query_xy=QUERY_XY):
    flow = GuessRecordingFlow()
    tracker = make_tracker("amfst", k=3, flow=flow, config=config)
    frame = np.zeros((120, 200, 3), np.uint8)
    steps = [tracker.init(frame, query_xy)]
    for t in range(1, 24):
        f = frame.copy()
        f[0, 0, 0] = t
        steps.append(tracker.track(f))
    return flow, steps


@pytest.mark.parametrize("initial_guess", ["latest", "neighbours"])
def test_kalman_prior_seeds_the_guess_of_hidden_points(initial_guess):
    # hidden_follows_guess off: the outputs of hidden points are held, so the guesses show alone what the prior does
    base = dict(tau_px=1.0, coherence_px=0.0, initial_guess=initial_guess, hidden_follows_guess=False)
    kalman_flow, kalman_steps = run_recording(TrackerConfig(prior="kalman", **base))
    plain_flow, plain_steps = run_recording(TrackerConfig(**base))
    for steps in (kalman_steps, plain_steps):
        assert (~steps[12].visible[HIDDEN]).all() and steps[12].visible[3:].all()
        assert steps[-1].visible.all()  # they come back after the cover
    # the guess at frame 17 (last covered frame) of points 0 and 1 (point 2 is back at 16): truth is QUERY + 17 v
    still = HIDDEN[:2]
    assert (~kalman_steps[16].visible[still]).all() and kalman_steps[16].visible[2]
    true_17 = QUERY_XY[still] + 17 * GuessRecordingFlow.VELOCITY_XY
    err_kalman = np.linalg.norm(kalman_flow.guesses[17][still] - true_17, axis=1)
    err_plain = np.linalg.norm(plain_flow.guesses[17][still] - true_17, axis=1)
    # nine noiseless constant-velocity measurements: the extrapolation over 8 hidden frames is within 0.5 px
    assert err_kalman.max() < 0.5
    if initial_guess == "latest":
        # the held position (frame 9) is 8 frames * |v| = 13.4 px behind
        np.testing.assert_allclose(err_plain, 8 * np.linalg.norm(GuessRecordingFlow.VELOCITY_XY), rtol=1e-5)
    # visible points keep their latest position as the guess
    np.testing.assert_array_equal(kalman_flow.guesses[17][3:], kalman_steps[16].positions_xy[3:])
    # the outputs of the hidden points are held, prior or not (the prior only moves the guess)
    np.testing.assert_array_equal(kalman_steps[15].positions_xy[still], kalman_steps[9].positions_xy[still])
    # ... until they are re-found at their true positions
    np.testing.assert_allclose(kalman_steps[-1].positions_xy, QUERY_XY + 23 * GuessRecordingFlow.VELOCITY_XY, atol=1e-4)


def test_restore_gate_is_off_where_the_guess_is_the_held_position():
    # six visible points (enough to carry guesses) and three hidden for frames 10-17: with initial_guess
    # "latest" a hidden point's guess stays where it was lost, 8 frames x |v| = 13.4 px behind at frame 17
    # and further after, so a gate measured from it would refuse the true position forever
    query_xy = np.vstack([QUERY_XY[HIDDEN], np.array([[90 + 15 * i, 40 + 8 * i] for i in range(6)], np.float32)])
    _, steps = run_recording(TrackerConfig(tau_px=1.0, coherence_px=0.0, initial_guess="latest",
                                           hidden_follows_guess=False, restore_gate_px=5.0), query_xy)
    assert (~steps[12].visible[:3]).all() and steps[12].visible[3:].all()
    assert steps[-1].visible.all()
    np.testing.assert_allclose(steps[-1].positions_xy, query_xy + 23 * GuessRecordingFlow.VELOCITY_XY, atol=1e-4)


def test_tracker_prior_config():
    cfg = TrackerConfig(prior="kalman", prior_process_var_px2=0.3, prior_velocity_decay=0.9)
    assert cfg.kalman_config() == KalmanPriorConfig(process_var_px2=0.3, measurement_var_px2=0.25,
                                                    velocity_decay=0.9)
    with pytest.raises(ValueError, match="prior"):
        TrackerConfig(prior="particle")
    with pytest.raises(ValueError, match="initial_guess"):
        TrackerConfig(prior="kalman", initial_guess="none")
    with pytest.raises(ValueError, match="velocity_decay"):
        TrackerConfig(prior_velocity_decay=2.0)
