"""The front-camera picture: things are where the camera model says, and a person sees a road.

test_contact_sheet writes docs/figures/sim-contact-sheet.png, the picture docs/model-card.md shows.
"""

import dataclasses
from pathlib import Path

import cv2
import numpy as np
from linkvla.core.camera import SIMLINGO_CAMERA, project
from linkvla.sim.language import instruction
from linkvla.sim.render import CAR_HEIGHT, LABELS, OBJECT_SIZE, label_map, render
from linkvla.sim.scene import MODES, lane_centre, sample_scene

SHEET = Path(__file__).parents[2] / "docs" / "figures" / "sim-contact-sheet.png"


def pixel(img, point):
    u, v = project(np.array([point], float), SIMLINGO_CAMERA, img.shape[1], img.shape[0])[0]
    return img[int(round(v)), int(round(u))].astype(int)


def test_frame_shape_determinism_sky_road_grass():
    s = sample_scene(11, "none")
    img = render(s)
    assert img.shape == (512, 1024, 3) and img.dtype == np.uint8
    assert np.array_equal(img, render(s))
    tol = 4 * s.looks.noise + 6
    assert np.abs(pixel(img, (8.0, 0.0)) - [s.looks.asphalt, s.looks.asphalt, s.looks.asphalt + 5]).max() < tol
    assert np.abs(img[5, 512].astype(int) - s.looks.sky).max() < tol
    c, n = lane_centre(s.curvature, np.array([8.0]))
    grass = c[0] + (s.n_lanes * 3.5 + 6.0) * n[0]
    assert np.abs(pixel(img, grass) - s.looks.grass).max() < tol


def test_objects_lead_car_and_stop_line_are_drawn_where_they_stand():
    for seed in range(40):
        s = sample_scene(seed, "objects")
        img = render(s)
        o = s.objects[0]
        c, n = lane_centre(s.curvature, np.array([o.s]))
        base = c[0] + o.offset * n[0]
        depth = base[0] - SIMLINGO_CAMERA["mount_x_m"]
        f = 512 / np.tan(np.radians(55))
        u, v = project(base[None], SIMLINGO_CAMERA, 1024, 512)[0]
        v_mid = v - 0.5 * f * OBJECT_SIZE[o.kind][1] / depth  # half-way up, clear of stripes and bands
        from linkvla.sim.scene import OBJECT_COLORS

        got = img[int(v_mid), int(u)].astype(int)
        assert np.abs(got - OBJECT_COLORS[o.color]).max() < 40, (seed, o, got)
    lead = next(sample_scene(i) for i in range(300) if sample_scene(i).lead is not None)
    c, _ = lane_centre(lead.curvature, np.array([lead.lead[0]]))
    img = render(lead)
    u, v = project(c, SIMLINGO_CAMERA, 1024, 512)[0]
    v -= 0.25 * 512 / np.tan(np.radians(55)) * CAR_HEIGHT / (c[0, 0] + 1.5)  # a quarter up the car's back
    assert np.abs(img[int(v), int(u)].astype(int) - lead.looks.asphalt).max() > 25  # the car, not the road
    line = next(sample_scene(i, "none") for i in range(300) if sample_scene(i, "none").stop_line is not None)
    c, _ = lane_centre(line.curvature, np.array([line.stop_line + 0.3]))
    assert pixel(render(line), c[0]).min() > 200  # white paint


def test_label_map_marks_the_pixels_each_element_changes():
    """An object's pixels are what render changes when the object is there, labelled with its lane side; the
    lead car and the stop line are labelled where they stand; an empty road is all background."""
    empty = next(sample_scene(i, "none") for i in range(300) if not sample_scene(i, "none").objects
                 and sample_scene(i, "none").lead is None and sample_scene(i, "none").stop_line is None)
    assert not label_map(empty).any()
    sides = set()
    for seed in range(20):
        s = sample_scene(seed, "objects")
        if s.lead is not None or s.stop_line is not None:  # the object alone (the car's colour is drawn
            continue  # from the noise generator: no clean difference)
        bare = dataclasses.replace(s, objects=(), target_object=None)
        changed = (render(s) != render(bare)).any(-1)
        labels = label_map(s)
        side = LABELS.index("object left" if s.objects[0].offset < 0 else "object right")
        sides.add(side)
        assert set(np.unique(labels)) <= {0, side}, seed
        marked = labels == side
        iou = (marked & changed).sum() / (marked | changed).sum()
        assert iou > 0.85, (seed, iou)  # the anti-aliased rim is all they differ by
    assert sides == {1, 2}
    lead = next(sample_scene(i) for i in range(300) if sample_scene(i).lead is not None and not sample_scene(i).objects)
    c, _ = lane_centre(lead.curvature, np.array([lead.lead[0]]))
    u, v = project(c, SIMLINGO_CAMERA, 1024, 512)[0]
    v -= 0.25 * 512 / np.tan(np.radians(55)) * CAR_HEIGHT / (c[0, 0] + 1.5)
    assert label_map(lead)[int(v), int(u)] == LABELS.index("lead car")
    line = next(sample_scene(i, "none") for i in range(300) if sample_scene(i, "none").stop_line is not None)
    c, _ = lane_centre(line.curvature, np.array([line.stop_line + 0.3]))
    u, v = project(c, SIMLINGO_CAMERA, 1024, 512)[0]
    assert label_map(line)[int(round(v)), int(round(u))] == LABELS.index("stop line")


def test_contact_sheet():
    tiles = []
    for i, mode in enumerate(MODES + ("none", "objects")):
        s = sample_scene(100 + i, mode)
        img = cv2.resize(render(s)[:359], (512, 180), interpolation=cv2.INTER_AREA)
        label = f"{mode}: {instruction(s) or 'no instruction'}  v={s.speed:.1f} m/s"
        cv2.rectangle(img, (0, 0), (512, 22), (40, 40, 40), -1)
        cv2.putText(img, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(img)
    sheet = np.vstack([np.hstack(tiles[r * 3 : r * 3 + 3]) for r in range(3)])
    SHEET.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(SHEET), sheet)
    assert cv2.imread(str(SHEET)).shape == (540, 1536, 3)
