"""The LiDAR (stages/sim/lidar.py): hand-built scenes with known readings, and random scenes
against shapely's ray intersections."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, box

from stages.sim.lidar import Lidar
from tests.conftest import box_ring, room


def test_a_wall_at_a_known_distance():
    m = room([])  # 300 x 300, no obstacles
    lidar = Lidar([m], beams=4, reach=80.0, radius=10.0)
    s = lidar.scan(np.array([[[50.0, 150.0]]]))[0, 0]
    # beams at 0, 90, 180, 270 degrees: open, open, the wall 50 away, open
    assert s == pytest.approx([80.0, 80.0, 50.0, 80.0])


def test_a_robot_hides_the_robot_behind_it():
    m = room([])
    lidar = Lidar([m], beams=8, reach=200.0, radius=10.0)
    x = np.array([[[100.0, 150.0], [130.0, 150.0], [160.0, 150.0]]])
    s = lidar.scan(x)
    assert s[0, 0, 0] == pytest.approx(20.0)  # the near disk's surface, not the far one's
    assert s[0, 1, 0] == pytest.approx(20.0) and s[0, 1, 4] == pytest.approx(20.0)  # 30 between centres, minus r
    assert s[0, 2, 4] == pytest.approx(20.0)  # looking back: the middle robot
    assert s[0, 2, 0] == pytest.approx(140.0)  # looking ahead: the wall at x = 300


def test_an_obstacle_edge_and_the_heading_turn_the_scan():
    m = room([box_ring(200, 100, 250, 200)])
    lidar = Lidar([m], beams=4, reach=80.0, radius=10.0)
    x = np.array([[[150.0, 150.0]]])
    assert lidar.scan(x)[0, 0, 0] == pytest.approx(50.0)
    turned = lidar.scan(x, np.array([[np.pi / 2]]))[0, 0]
    assert turned[3] == pytest.approx(50.0)  # beam 3 now points along +x
    assert turned[0] == pytest.approx(80.0)


def test_a_car_is_seen_as_its_rectangle():
    m = room([])
    lidar = Lidar([m], beams=4, reach=100.0, length=20.0, width=12.0)
    # the second car stands 40 ahead, turned across the beam: its long side (20) faces the first
    x = np.array([[[100.0, 150.0], [140.0, 150.0]]])
    s = lidar.scan(x, np.array([[0.0, np.pi / 2]]))
    assert s[0, 0, 0] == pytest.approx(40.0 - 6.0)
    s = lidar.scan(x, np.array([[0.0, 0.0]]))
    assert s[0, 0, 0] == pytest.approx(40.0 - 10.0)


def test_inactive_environments_read_the_range_and_an_overlap_reads_zero():
    m = room([])
    lidar = Lidar([m, m], beams=4, reach=50.0, radius=10.0)
    x = np.array([[[100.0, 150.0], [105.0, 150.0]], [[100.0, 150.0], [200.0, 150.0]]])
    s = lidar.scan(x, active=np.array([True, False]))
    assert (s[1] == 50.0).all()
    assert (s[0, 0] == 0.0).all()  # it starts inside the other disk


def test_random_scenes_agree_with_shapely():
    rng = np.random.default_rng(3)
    for trial in range(6):
        obstacles = []
        for _ in range(5):
            x0, y0 = rng.uniform(20, 250, 2)
            w, h = rng.uniform(10, 40, 2)
            obstacles.append(box_ring(x0, y0, x0 + w, y0 + h))
        m = room(obstacles)
        n, beams, reach, r = 6, 32, 90.0, 10.0
        pos = rng.uniform(15, 285, (n, 2))
        heading = rng.uniform(-np.pi, np.pi, n)
        scan = Lidar([m], beams, reach, radius=r).scan(pos[None], heading[None])[0]
        frame = box(0, 0, 300, 300).exterior
        solids = [shapely.Polygon(o) for o in obstacles]
        for i in range(n):
            others = [Point(pos[j]).buffer(r, quad_segs=256) for j in range(n) if j != i]
            things = shapely.union_all(solids + others + [frame])
            for k in range(beams):
                a = heading[i] + 2 * np.pi * k / beams
                p = pos[i]
                if things.contains(Point(p)) or any(o.contains(Point(p)) for o in solids):
                    continue  # a robot started inside an obstacle: no beam to compare
                ray = LineString([p, p + reach * np.array([np.cos(a), np.sin(a)])])
                hit = ray.intersection(things)
                want = reach if hit.is_empty else min(reach, Point(p).distance(hit))
                assert scan[i, k] == pytest.approx(want, abs=1e-2), (trial, i, k)


def test_a_footprint_must_be_a_disk_or_a_rectangle():
    with pytest.raises(ValueError, match="disk .* or a rectangle"):
        Lidar([room([])], 8, 80.0)
    with pytest.raises(ValueError, match="beams >= 1"):
        Lidar([room([])], 0, 80.0, radius=10.0)
