"""Car-like robots: the kinematic bicycle, exact rectangle collisions, the car modulator."""

import numpy as np
import pytest

from stages.artefacts.instances import read_instances
from stages.config import Config
from tests.conftest import box_ring, room


def car_config(**car) -> Config:
    c = Config()
    c.robot.model, c.robot.radius, c.sim.modulator = "car", 14.0, "car-orca"
    for k, v in car.items():
        setattr(c.car, k, v)
    return c


def test_the_bicycle_drives_the_closed_form_arc():
    from stages.sim.car import CarRobot, slip

    car = CarRobot.from_config(car_config())
    x0 = np.array([[[100.0, 50.0, 0.7]]])
    for v, delta in [(2.0, 0.4), (-1.2, -0.5), (3.0, 0.0), (1.0, 0.6)]:
        u = np.array([[[v, delta]]])
        x = x0.copy()
        for _ in range(40):
            x = car.step(x, u, 0.5)
        beta, th0 = slip(delta), x0[0, 0, 2]
        t = 20.0
        if delta == 0:
            want = x0[0, 0, :2] + v * t * np.array([np.cos(th0), np.sin(th0)])
        else:
            R = car.wheelbase / (2 * np.sin(beta))  # the centre's circle, signed
            w = v / R
            c = x0[0, 0, :2] + R * np.array([-np.sin(th0 + beta), np.cos(th0 + beta)])
            a = th0 + beta + w * t
            want = c + R * np.array([np.sin(a), -np.cos(a)])
            assert np.isclose(np.mod(x[0, 0, 2] - th0 - w * t + np.pi, 2 * np.pi), np.pi)
        assert np.allclose(x[0, 0, :2], want, atol=1e-9)
    assert np.isclose(car.turning_radius, car.wheelbase / (2 * np.sin(slip(car.max_steer))))
    fast = car.step(x0, np.array([[[99.0, 9.0]]]), 1.0)  # clipped to max speed and steering
    assert np.allclose(fast, car.step(x0, np.array([[[car.max_speed, car.max_steer]]]), 1.0))
    back = car.step(x0, np.array([[[-99.0, 0.0]]]), 1.0)
    assert np.isclose(np.linalg.norm(back[0, 0, :2] - x0[0, 0, :2]), car.reverse_speed)


def test_rectangle_overlaps_match_shapely():
    from shapely.geometry import Polygon

    from stages.geometry.rects import corners
    from stages.sim.collisions import RectCollisionJudge

    rng = np.random.default_rng(3)
    L, W = 20.0, 12.0
    m = room([box_ring(120, 100, 180, 200), [[40, 230], [90, 260], [60, 280], [70, 255]]])  # a box and a non-convex quad
    judge = RectCollisionJudge([m], L, W)
    walls = Polygon([(0, 0), (300, 0), (300, 300), (0, 300)]).exterior
    obstacles = [Polygon(o) for o in m.obstacles]
    agree = {True: 0, False: 0}
    for _ in range(400):
        x = rng.uniform(0, 300, (1, 2, 2))
        x[0, 1] = x[0, 0] + rng.uniform(-25, 25, 2)  # often close enough to touch
        th = rng.uniform(-np.pi, np.pi, (1, 2))
        rects = [Polygon(corners(x[0, i], th[0, i], L, W)) for i in range(2)]
        pair = rects[0].intersection(rects[1]).area > 1e-9
        hits = sum(any(r.intersection(o).area > 1e-9 for o in obstacles) or r.intersects(walls) for r in rects)
        got = judge.step(x, None, th)[0]
        assert (got[0] == 1) == pair and got[1] == hits, (x, th, got, pair, hits)
        agree[pair] += 1
    assert min(agree.values()) > 40  # both outcomes were tried


def _drive(config, m, starts, targets, headings, steps=200, park=0.0):
    """Cars driving straight for their targets (preferred velocity toward them, 0 within ``park``, as
    the expert's capt.park_radius) through the car modulator."""
    from stages.sim.car import CarRobot
    from stages.sim.modulators import modulator_for
    from stages.sim.modulators.base import Snapshot

    car = CarRobot.from_config(config)
    mod = modulator_for(config, [m])
    judge = car.collision_judge([m])
    state = np.concatenate([starts, headings[..., None]], axis=-1)[None]
    vel = np.zeros((1, len(starts), 2))
    worst = np.zeros(2, int)
    for _ in range(steps):
        x = car.position(state)
        pref = targets[None] - x
        pref *= np.minimum(1.0, config.sim.speed / np.maximum(np.linalg.norm(pref, axis=-1, keepdims=True), 1e-9))
        pref[np.linalg.norm(targets[None] - x, axis=-1) < park] = 0.0
        snap = Snapshot(x, vel, car.heading(state), np.full((1, len(starts)), car.footprint_radius), np.ones((1, len(starts)), bool))
        v = mod.modulate(snap, pref)
        state = car.step(state, v, config.sim.dt)
        vel = car.velocity(state, v)
        worst = np.maximum(worst, judge.step(car.position(state), None, car.heading(state))[0])
    return car.position(state)[0], worst


def test_the_car_modulator_keeps_head_on_cars_and_a_car_at_a_wall_apart():
    c = car_config()
    m = room([])
    end, worst = _drive(c, m, np.array([[60.0, 150.0], [240.0, 151.0]]), np.array([[250.0, 150.0], [50.0, 150.0]]),
                        np.array([0.0, np.pi]), steps=400)
    assert worst.tolist() == [0, 0]
    assert np.linalg.norm(end - np.array([[250.0, 150.0], [50.0, 150.0]]), axis=1).max() < 20  # they passed each other
    end, worst = _drive(c, m, np.array([[200.0, 150.0]]), np.array([[330.0, 150.0]]), np.array([0.0]))  # target beyond the wall
    assert worst.tolist() == [0, 0] and end[0, 0] > 270  # up to the wall, never into it


def test_a_trackable_velocity_is_tracked_within_the_error_bound():
    from stages.sim.car import CarRobot
    from stages.sim.modulators.car import ANGLES, trackable_speeds, tracking_error

    c = car_config()
    car = CarRobot.from_config(c)
    limits = trackable_speeds(car, c.car.track_error, c.orca.time_horizon, c.car.lookahead, c.sim.dt)
    assert limits[0] == car.max_speed and limits.min() > 0  # straight ahead at full speed; creeping any way
    angles = np.linspace(0, np.pi, ANGLES)
    err = tracking_error(car, angles, limits, c.orca.time_horizon, c.car.lookahead, c.sim.dt)
    assert err.max() <= c.car.track_error
    # a hand-built case: 25 degrees off the axis at full speed, held for the horizon, from rest
    e = tracking_error(car, np.array([np.radians(25)]), np.array([car.max_speed]), c.orca.time_horizon, c.car.lookahead, c.sim.dt)
    assert 0.1 < e[0] <= c.car.track_error  # it does deviate, within E
    e = tracking_error(car, np.array([np.pi / 2]), np.array([car.max_speed]), c.orca.time_horizon, c.car.lookahead, c.sim.dt)
    assert e[0] > c.car.track_error  # a right angle at full speed is not trackable: the bound is needed


def test_car_config_is_checked(tmp_path, invoke):
    for text, fragment in [("robot: {model: car, radius: 10}\nsim: {modulator: car-orca}\n", "robot.radius: expected at least 13.66"),
                           ("robot: {model: car, radius: 14}\n", "sim.modulator: expected car-orca with robot.model: car"),
                           ("sim: {modulator: car-orca}\n", "sim.modulator: expected car-orca with robot.model: car"),
                           ("robot: {model: car, radius: 14}\nsim: {modulator: car-orca}\ncar: {max_steer: 2}\n", "car.max_steer")]:
        (tmp_path / "c.yaml").write_text(text)
        r = invoke("maps", "generate", "--config", tmp_path / "c.yaml", "--count", "1", "--out", tmp_path / "m.h5")
        assert r.exit_code == 2 and fragment in r.output, r.output


def test_cars_start_at_seeded_random_headings_that_touch_nothing():
    """scenario.start_heading random (the default): headings come from a stream of their own, so the starts and
    targets are those of start_heading zero; the same seed gives the same headings; no start pose overlaps
    another car or an obstacle (a car fits its planning disk at any heading); a disk gets none."""
    from stages.sim.instances import generate
    from stages.sim.models import robot_model

    maps = [room([box_ring(100, 100, 140, 200), box_ring(200, 40, 260, 80)]), room([box_ring(60, 150, 240, 170)], mid="000001")]
    cfg, zero = car_config(), car_config()
    zero.scenario.start_heading = "zero"
    rand, again, other = (generate(cfg, maps, 15, list(range(40)), s) for s in (3, 3, 4))
    flat = generate(zero, maps, 15, list(range(40)), 3)
    assert flat.headings is None and np.array_equal(rand.starts, flat.starts) and np.array_equal(rand.targets, flat.targets)
    assert rand.headings.shape == (40, 15) and np.array_equal(rand.headings, again.headings)
    assert not np.allclose(rand.headings, other.headings)
    assert np.all((rand.headings >= -np.pi) & (rand.headings < np.pi)) and np.std(rand.headings) > 1.5  # uniform: 1.81
    robot = robot_model(cfg)
    for mid in ("000000", "000001"):
        b = [i for i, m in enumerate(rand.map_ids) if m == mid]
        judge = robot.collision_judge([maps[int(mid)]] * len(b))
        assert judge.step(rand.starts[b], None, rand.headings[b]).sum() == 0
    assert generate(Config(), maps, 15, [0], 3).headings is None


def test_a_car_rollout_starts_at_its_instances_headings(tmp_path, invoke):
    """Given instances' headings are where the cars start; a rollout from --seed starts at the same seeded ones."""
    from stages.artefacts import read_rollouts

    (tmp_path / "c.yaml").write_text("robot: {model: car, radius: 14.0}\nsim: {modulator: car-orca}\n")
    cfg = ["--config", tmp_path / "c.yaml"]
    assert invoke("maps", "generate", "--count", "1", "--out", tmp_path / "m.h5", *cfg).exit_code == 0
    assert invoke("routers", "build", "--maps", tmp_path / "m.h5", "--out", tmp_path / "r.h5", *cfg).exit_code == 0
    r = invoke("instances", "generate", "--maps", tmp_path / "m.h5", "--robots", 4, "--episodes", 2, "--seed", 5, "--out", tmp_path / "i.h5", *cfg)
    assert r.exit_code == 0, r.output
    common = ["--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--horizon", 1, *cfg]
    assert invoke("expert", "rollout", *common, "--instances", tmp_path / "i.h5", "--out", tmp_path / "a.h5").exit_code == 0
    assert invoke("expert", "rollout", *common, "--robots", 4, "--episodes", 2, "--seed", 5, "--out", tmp_path / "b.h5").exit_code == 0
    inst, _ = read_instances(tmp_path / "i.h5")
    (a, _), (b, _) = read_rollouts(tmp_path / "a.h5"), read_rollouts(tmp_path / "b.h5")
    for k in range(2):
        assert np.array_equal(a[k].headings[0], inst.headings[k]) and np.array_equal(b[k].headings[0], inst.headings[k])


@pytest.mark.slow
def test_expert_cars_store_headings_and_footprint_and_never_overlap(tmp_path, invoke):
    from stages.artefacts import read_rollouts

    (tmp_path / "c.yaml").write_text("robot: {model: car, radius: 14.0}\nsim: {modulator: car-orca}\n")
    cfg = ["--config", tmp_path / "c.yaml"]
    assert invoke("maps", "generate", "--count", "2", "--out", tmp_path / "m.h5", *cfg).exit_code == 0
    assert invoke("routers", "build", "--maps", tmp_path / "m.h5", "--out", tmp_path / "r.h5", *cfg).exit_code == 0
    r = invoke("expert", "rollout", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--robots", "3", "--episodes", "4",
               "--horizon", "300", "--out", tmp_path / "e.h5", *cfg)
    assert r.exit_code == 0, r.output
    eps, _ = read_rollouts(tmp_path / "e.h5")
    for e in eps:
        assert e.robot == "car" and e.attrs["length"] == 20.0 and e.attrs["reference"] == "centre"
        assert e.headings.shape == e.positions.shape[:2] and np.ptp(e.headings) > 0
        assert e.collisions.sum() == 0
        assert np.all(np.abs(e.modulated[:, :, 1]) <= 0.6 + 1e-12)  # controls are (v, delta) within the limits


def test_a_car_inside_a_walls_padding_backs_out_instead_of_stopping():
    """A car 14.2 from a wall (inside ORCA's padding around it), nosing toward it, wants to go on along
    the wall: every forward speed closes in and is refused (before the backing out, it stood there for
    good). It backs out and gets there, never touching (and parks: without a park radius a car circles its
    target, and where it is at step 400 is the phase of that circle)."""
    c = car_config()
    start, goal = np.array([[285.8, 100.0]]), np.array([[270.0, 250.0]])
    end, worst = _drive(c, room([]), start, goal, np.array([1.2]), steps=400, park=5.0)
    assert worst.tolist() == [0, 0]
    assert np.linalg.norm(end[0] - goal[0]) < 10


def _pose_clear(segs, ring_of, x, y, th, margin=0.0):
    """The default 20 x 12 rectangle at (x, y, th) clears every edge by ``margin``."""
    from stages.sim.manoeuvre import rect_free

    return rect_free(x, y, th, 10.0, 6.0, margin, segs, ring_of, np.zeros((0, 3)), 0.0)


def test_a_manoeuvre_turns_a_car_nosing_into_a_wall_along_it_without_touching():
    """A car 15 from a wall, facing it, wants to drive along it: the search finds arcs that leave it
    facing along the wall (within ALIGNED) and clear of ORCA's padding, and every step of them keeps
    its rectangle off the wall."""
    from stages.sim.collisions import _segments
    from stages.sim.manoeuvre import PRIMITIVES, _arc, clearance, plan
    from stages.sim.modulators.car import ALIGNED, ARC_STEPS

    c = car_config()
    segs, ring_of, _ = _segments([room([])])
    x, y, th, want, pad = 285.0, 150.0, 0.0, np.pi / 2, 14.16
    seq, done = plan(x, y, th, want, segs, ring_of, np.zeros((0, 3)), 10.0, 6.0, 1.0, 2.0, c.car.wheelbase, c.car.max_steer,
                     1.5, ARC_STEPS, 4, ALIGNED, pad)
    assert done and (seq >= 0).sum() >= 1
    for k in seq[seq >= 0]:
        for _ in range(ARC_STEPS):
            x, y, th = _arc(x, y, th, PRIMITIVES[k, 0] * 1.5, PRIMITIVES[k, 1] * c.car.max_steer, c.car.wheelbase)
            assert _pose_clear(segs, ring_of, x, y, th)
    assert abs((th - want + np.pi) % (2 * np.pi) - np.pi) <= ALIGNED and clearance(x, y, segs) >= pad


def test_a_boxed_in_car_gets_no_manoeuvre_that_touches():
    """A car in a pocket barely larger than itself: every arc meets a wall, so the plan is empty."""
    from stages.sim.collisions import _segments
    from stages.sim.manoeuvre import plan

    c = car_config()
    pocket = room([box_ring(0, 0, 300, 138), box_ring(0, 162, 300, 300), box_ring(0, 138, 138, 162), box_ring(162, 138, 300, 162)])
    segs, ring_of, _ = _segments([pocket])
    seq, done = plan(150.0, 150.0, 0.0, np.pi / 2, segs, ring_of, np.zeros((0, 3)), 10.0, 6.0, 1.0, 2.0, c.car.wheelbase,
                     c.car.max_steer, 1.5, 6, 4, 0.3, 14.16)
    assert not done and (seq < 0).all()


def test_a_car_swinging_its_corner_into_a_neighbour_is_halted():
    """Side by side 13 apart: full lock toward the neighbour swings the rectangle into it (halted), full
    lock away does not, and a car far off is never halted."""
    from stages.sim.manoeuvre import closing_in

    c = car_config()
    x = np.array([[[100.0, 100.0], [100.0, 113.5], [300.0, 300.0]]])
    heading = np.zeros((1, 3))
    active = np.ones((1, 3), bool)
    toward = np.array([[[3.0, 0.6], [0.0, 0.0], [3.0, 0.6]]])
    away = np.array([[[3.0, -0.6], [0.0, 0.0], [3.0, -0.6]]])
    still = np.zeros((1, 3))
    assert closing_in(x, heading, toward, active, still, 10.0, 6.0, 1.0, c.car.wheelbase).tolist() == [[True, False, False]]
    assert closing_in(x, heading, away, active, still, 10.0, 6.0, 1.0, c.car.wheelbase).tolist() == [[False, False, False]]
    # 16 apart (4 between the rectangles): swinging toward is allowed while the neighbour stands, not while
    # it may close in by its step of 3 at the same time
    x[0, 1, 1] = 116.0
    assert not closing_in(x, heading, toward, active, still, 10.0, 6.0, 1.0, c.car.wheelbase)[0, 0]
    assert closing_in(x, heading, toward, active, np.array([[0.0, 3.0, 0.0]]), 10.0, 6.0, 1.0, c.car.wheelbase)[0, 0]


def test_a_car_whose_target_is_inside_its_turning_circle_reaches_it_and_stops():
    """The target 12 to the car's left, inside the full-lock circle (radius 21.6), which no forward arc
    reaches: the car gets there by turning legs, and stops within the park radius."""
    c = car_config()
    goal = np.array([[150.0, 162.0]])
    end, worst = _drive(c, room([]), np.array([[150.0, 150.0]]), goal, np.array([0.0]), steps=300, park=5.0)
    assert worst.tolist() == [0, 0]
    assert np.linalg.norm(end[0] - goal[0]) < 5




def test_a_car_halted_by_its_swinging_nose_backs_out_with_its_wheels_straight():
    """Two cars 22 apart, from a 15-car expert episode where both stood for 450 steps: the front one
    wants a point behind it and to its left, the rear one wants the front one's place. Reversing at
    full lock would swing the front car's nose toward the other, so it is halted; with the wheels
    straight it backs away, and that is what it does. The rear one stays halted."""
    from stages.config import load_config
    from stages.sim.car import CarRobot
    from stages.sim.modulators import modulator_for
    from stages.sim.modulators.base import Snapshot

    c = load_config("configs/car.yaml")
    car, m = CarRobot.from_config(c), room([], 700.0, 700.0)
    x = np.array([[[58.978, 337.839], [77.427, 325.626]]])
    heading = np.array([[0.0880, 0.4844]])
    preferred = np.array([[[-2.734, -1.235], [-2.768, 1.157]]])
    snap = Snapshot(x, np.zeros((1, 2, 2)), heading, np.full((1, 2), car.footprint_radius), np.ones((1, 2), bool))
    control = modulator_for(c, [m]).modulate(snap, preferred)[0]
    assert control[0, 0] < -0.1 and control[0, 1] == 0.0  # backing, wheels straight
    assert control[1, 0] == 0.0  # halted: it would close in on the first


def test_a_car_facing_away_from_a_long_way_turns_round_instead_of_reversing_it():
    """A car facing -x with its target 500 ahead along +x: reversing the whole way at the reverse speed (1.5 a
    step) would take 333 steps; having reversed REVERSE_PATIENCE steps it turns round and drives the rest forward."""
    from stages.sim.modulators.car import REVERSE_PATIENCE

    c = car_config()
    goal = np.array([[600.0, 150.0]])
    end, worst = _drive(c, room([], 700.0, 300.0), np.array([[100.0, 150.0]]), goal, np.array([np.pi]), steps=260, park=5.0)
    assert worst.tolist() == [0, 0]
    assert np.linalg.norm(end[0] - goal[0]) < 5
    assert REVERSE_PATIENCE * c.car.reverse_speed * c.sim.speed < 100  # it reverses a short way only
