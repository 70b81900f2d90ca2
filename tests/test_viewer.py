"""The viewer, the video and the picture strips: the HTML page in a real headless Chromium, the
CPU rasteriser against trimesh's ray casting, the files decoded back by ffmpeg and Pillow."""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from pykin_grasp import objects
from pykin_grasp.body import Pose
from pykin_grasp.motion import BodyRef, MethodContext, ObjectRef, get_method
from pykin_grasp.viz import draw_strip, motion_meshes, write_video, write_viewer
from pykin_grasp.viz import video as video_module
from pykin_grasp.viz.video import side_view_yaw
from pykin_grasp.viz.meshes import as_named_motions
from pykin_grasp.viz.render import Camera, Canvas, MotionRenderer
from pykin_grasp.viz.viewer import quantise_frames


def _interp_motion(body_model, length, reach, seed):
    """``interp`` from the standing pose to the rest pose (arms out) ``reach`` m ahead: the body
    walks and lifts its arms, so every frame differs; with a mug on a table beside the end."""
    shape = body_model.random_shapes(1, seed=seed)[0]
    with torch.no_grad():
        initial = body_model.standing_pose(shape).to_vector()
        target = body_model.rest_pose().to_vector().clone()
    target[:3] = initial[:3] + torch.tensor([0.3, -reach, 0.0], dtype=initial.dtype)
    context = MethodContext.of(body_model, BodyRef("anny", shape.numpy()))
    motion = get_method("interp")(initial, target, context, length)
    table = objects.Table(height=0.75, size=(0.8, 0.5), center=(0.3, -reach - 0.6))
    pose = np.eye(4)
    pose[:3, 3] = (0.3, -reach - 0.5, 0.75)
    return motion.replace(object=ObjectRef("mug", pose=pose), table=table)


@pytest.fixture(scope="module")
def motions(anny_body):
    return {"walk": _interp_motion(anny_body, 24, 0.6, seed=1), "long reach": _interp_motion(anny_body, 16, 1.0, seed=2)}


def _forward_vertices(body_model, motion) -> np.ndarray:
    """(T, V, 3) the body model's own forward with the shape (not the ShapedBody path)."""
    with torch.no_grad():
        pose = Pose.from_vector(motion.X.to(body_model.dtype), body_model)
        return body_model.forward(pose, motion.body.shape_tensor(body_model.dtype), vertices=True).vertices.numpy()


# ---- the scene and its encoding ------------------------------------------------------------


def test_motion_meshes_are_the_body_forward_and_the_placed_scene(anny_body, motions):
    motion = motions["walk"]
    meshes = motion_meshes(motion, anny_body)
    assert meshes.length == motion.length and meshes.fps == motion.fps
    np.testing.assert_allclose(meshes.body_vertices, _forward_vertices(anny_body, motion), atol=1e-5)
    np.testing.assert_array_equal(meshes.body_faces, anny_body.faces.numpy())
    placed = motion.object.load().mesh.copy().apply_transform(motion.object.pose)
    np.testing.assert_allclose(meshes.object_vertices, placed.vertices, atol=1e-6)
    table = trimesh.Trimesh(meshes.table_vertices, meshes.table_faces)
    assert table.is_watertight and table.bounds[1, 2] == pytest.approx(0.75) and table.bounds[0, 2] == pytest.approx(0.0)
    low, high = meshes.bounds()
    assert np.all(low <= meshes.body_vertices.min((0, 1)) + 1e-6) and np.all(high >= placed.bounds[1] - 1e-6)


def test_motion_meshes_refuse_another_body(anny_body, motions):
    for_smplx = motions["walk"].replace(body=BodyRef("smplx", np.zeros(10, np.float32)))
    with pytest.raises(ValueError, match="'smplx' body but body_model is 'anny'"):
        motion_meshes(for_smplx, anny_body)
    with pytest.raises(TypeError, match="Motion"):
        motion_meshes("walk.npz", anny_body)


def test_smplx_motions_are_shown_from_their_own_forward(synthetic_smplx_dir, tmp_path):
    """The other backend (a synthetic SMPL-X file, with pose correctives; its mesh is a sphere)."""
    from pykin_grasp import body

    smplx = body.load("smplx", synthetic_smplx_dir)
    shape = smplx.random_shapes(1, seed=3)[0]
    with torch.no_grad():
        initial = smplx.rest_pose().to_vector()
        target = initial.clone()
        target[:3] += torch.tensor([0.5, -0.4, 0.0])
    ref = BodyRef("smplx", shape.numpy(), model_path=str(synthetic_smplx_dir))
    motion = get_method("interp")(initial, target, MethodContext.of(smplx, ref), 6)
    meshes = motion_meshes(motion, smplx)
    np.testing.assert_allclose(meshes.body_vertices, _forward_vertices(smplx, motion), atol=1e-5)
    renderer = MotionRenderer(meshes, (160, 120))
    first, last = renderer.frame(0).astype(np.float64), renderer.frame(5).astype(np.float64)
    assert first.std() > 10 and np.abs(first - last).mean() > 0.5
    # An open mesh is drawn with its back faces: cut the sphere open and the renderer sees it.
    opened = MotionRenderer(replace(meshes, body_faces=meshes.body_faces[10:]), (160, 120))
    assert renderer.cull_body and not opened.cull_body
    page = write_viewer(motion, tmp_path, smplx).read_text()
    assert '"vertexCount":10475' in page


def test_quantised_frames_come_back_within_half_a_step():
    rng = np.random.default_rng(0)
    vertices = rng.uniform([-1.0, -2.0, 0.0], [2.0, 1.0, 1.8], size=(5, 300, 3))
    codes, lo, step = quantise_frames(vertices)
    np.testing.assert_allclose(step, 0.2e-3)
    np.testing.assert_allclose(lo, vertices.reshape(-1, 3).min(0))
    assert codes.dtype == np.uint16 and codes.min() == 0 and 14900 < codes.max() <= 15000
    assert np.abs(lo + step * codes - vertices).max() <= 0.1e-3 + 1e-12
    # A scene too wide for 65 536 steps of 0.2 mm gets a coarser grid on that axis only.
    wide = vertices * [10.0, 1.0, 1.0]
    codes, lo, step = quantise_frames(wide)
    assert step[0] == pytest.approx(np.ptp(wide[..., 0]) / 65535) and step[1] == pytest.approx(0.2e-3) and codes[..., 0].max() == 65535
    assert np.all(np.abs(lo + step * codes - wide) <= step / 2 + 1e-12)
    with pytest.raises(ValueError, match=r"\(T, V, 3\)"):
        quantise_frames(vertices[0])
    with pytest.raises(ValueError, match="step"):
        quantise_frames(vertices, step=0.0)


def test_motions_are_named_by_method_and_made_unique(motions):
    walk = motions["walk"]
    assert list(as_named_motions(walk)) == ["interp"]
    assert list(as_named_motions([walk, walk, walk])) == ["interp", "interp (2)", "interp (3)"]
    assert list(as_named_motions(motions)) == ["walk", "long reach"]
    with pytest.raises(ValueError, match="empty"):
        as_named_motions([])
    with pytest.raises(TypeError, match="Motion"):
        as_named_motions({"a": 3})
    with pytest.raises(TypeError, match="a Motion, a list"):
        as_named_motions(walk.X)


def test_viewer_page_is_one_offline_file(anny_body, motions, tmp_path):
    path = write_viewer(motions, tmp_path / "viewer", anny_body, title="a <b>test</b>")
    assert path == tmp_path / "viewer" / "index.html" and sorted(p.name for p in path.parent.iterdir()) == ["index.html"]
    page = path.read_text()
    # Nothing fetched: no script or style source, no address at all in the page.
    for reference in ("http://", "https://", "src=", "<link", "fetch(", "import "):
        assert reference not in page
    assert "a &lt;b&gt;test&lt;/b&gt;" in page and "<b>test" not in page
    data = json.loads(re.search(r'<script id="pykin-data" type="application/json">(.*?)</script>', page, re.S).group(1))
    assert [entry["name"] for entry in data["motions"]] == ["walk", "long reach"]
    assert [entry["frames"] for entry in data["motions"]] == [24, 16]
    # The body faces both motions share go in once.
    assert len({entry["body"]["faces"] for entry in data["motions"]}) == 1
    assert len({entry["body"]["positions"] for entry in data["motions"]}) == 2
    assert [len(entry["statics"]) for entry in data["motions"]] == [2, 2]  # table, object


def test_the_viewer_and_the_video_show_the_furnitures_legs(anny_body, motions, tmp_path):
    """The table of the motions stands on legs: its meshes are ``Table.solids`` box by box, the
    page carries all of them, and the video's frames show the legs under the top (pixels that a
    top alone, the same top as a shelf board, leaves to the ground)."""
    import base64
    import gzip

    motion = motions["walk"]
    table = motion.table
    assert table.kind == "table"
    meshes = motion_meshes(motion, anny_body)
    parts = trimesh.Trimesh(meshes.table_vertices, meshes.table_faces).split(only_watertight=True)
    found = sorted(np.round(part.bounds, 6).tolist() for part in parts)
    assert found == sorted(np.round(solid.mesh().bounds, 6).tolist() for solid in table.solids())  # top + 4 legs
    page = write_viewer(motion, tmp_path, anny_body).read_text()
    data = json.loads(re.search(r'<script id="pykin-data" type="application/json">(.*?)</script>', page, re.S).group(1))
    static = data["motions"][0]["statics"][0]  # the table first
    vertices = np.frombuffer(gzip.decompress(base64.b64decode(data["blobs"][static["vertices"]])), dtype="<f4").reshape(-1, 3)
    faces = np.frombuffer(gzip.decompress(base64.b64decode(data["blobs"][static["faces"]])), dtype="<u4").reshape(-1, 3)
    np.testing.assert_allclose(vertices, meshes.table_vertices)
    np.testing.assert_array_equal(faces, meshes.table_faces)
    # the video's renderer, its static parts (ground, furniture, object: the body is drawn over
    # them each frame): legs against a top alone
    top_alone = motion.replace(table=replace(table, kind="shelf"))
    images = []
    for shown in (motion, top_alone):
        renderer = MotionRenderer(motion_meshes(shown, anny_body), (320, 240))
        images.append((renderer.static.image().astype(np.int64), renderer.camera))
    (with_legs, camera), (top_only, other_camera) = images
    np.testing.assert_allclose(camera.eye, other_camera.eye)  # the same view (the body sets the bounds)
    changed = np.abs(with_legs - top_only).sum(axis=-1) > 0
    assert changed.sum() > 100
    # the changed pixels are where the legs project, below the top
    legs = np.concatenate([solid.mesh().vertices for solid in table.solids()[1:]])
    pixels = camera.project(legs)[:, :2]
    rows, columns = np.nonzero(changed)
    assert pixels[:, 0].min() - 1 <= columns.min() and columns.max() <= pixels[:, 0].max() + 1
    assert pixels[:, 1].min() - 1 <= rows.min() and rows.max() <= pixels[:, 1].max() + 1


def test_a_motion_without_object_or_table_is_shown_alone(anny_body, motions, tmp_path):
    bare = motions["walk"].replace(object=None, table=None)
    meshes = motion_meshes(bare, anny_body)
    assert meshes.object_vertices.shape == (0, 3) and meshes.table_faces.shape == (0, 3)
    page = write_viewer(bare, tmp_path, anny_body).read_text()
    assert '"statics":[]' in page
    image = MotionRenderer(meshes, (160, 120)).frame(5).astype(np.float64)
    assert image.std() > 10 and ((image[..., 2] > image[..., 0] + 40) & (image[..., 2] > 150)).sum() > 100


# ---- the page in a real browser --------------------------------------------------------------


def _browser():
    """Headless Chromium through selenium, or skip when no chromium / chromedriver is installed."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    driver = shutil.which("chromedriver")
    if chromium is None or driver is None:
        pytest.skip("no chromium + chromedriver installed (Debian: apt-get install chromium chromium-driver)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    # No GPU here: WebGL runs on SwiftShader (opting in avoids the deprecated automatic fallback).
    for flag in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=800,600",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(driver), options=options)


def _screenshot(browser) -> np.ndarray:
    from io import BytesIO

    from PIL import Image

    return np.asarray(Image.open(BytesIO(browser.get_screenshot_as_png())).convert("RGB")).astype(np.float64)


def _wait_ready(browser):
    """[ready, error, frameCount, motions] once the page has drawn its first frame or failed."""
    return browser.execute_async_script(
        """const done = arguments[arguments.length - 1];
           (function wait() {
             const v = window.pykinViewer;
             if (v && (v.ready || v.error)) done([v.ready, v.error, v.frameCount, v.motions]);
             else setTimeout(wait, 50);
           })();"""
    )


def test_viewer_plays_in_headless_chromium(anny_body, motions, tmp_path):
    path = write_viewer(motions, tmp_path / "viewer", anny_body)
    browser = _browser()
    try:
        from selenium.common.exceptions import TimeoutException

        browser.set_page_load_timeout(60)
        browser.set_script_timeout(60)
        browser.get(path.resolve().as_uri())
        try:
            state = _wait_ready(browser)
        except TimeoutException:
            pytest.fail(f"the page never became ready; its console: {browser.get_log('browser')}")
        assert state == [True, None, 24, ["walk", "long reach"]]
        shots = []
        for frame in (0, 23):
            assert browser.execute_script("return window.pykinViewer.setFrame(arguments[0])", frame) == frame
            shots.append(_screenshot(browser))
        for shot in shots:
            assert shot.std() > 10, "a blank screenshot"
            # The body's blue is on screen, not only the ground and the controls.
            blue = (shot[..., 2] > shot[..., 0] + 40) & (shot[..., 2] > 150)
            assert blue.sum() > 2000
        assert np.abs(shots[0] - shots[1]).mean() > 1.0 and (np.abs(shots[0] - shots[1]).max(-1) > 30).sum() > 1000
        # The controls: a drag orbits the camera (same frame, another picture), the wheel
        # zooms, the play button plays on from the paused frame.
        from selenium.webdriver.common.action_chains import ActionChains
        from selenium.webdriver.common.by import By

        canvas = browser.find_element(By.ID, "view")
        ActionChains(browser).move_to_element(canvas).click_and_hold().move_by_offset(150, 40).release().perform()
        orbited = _screenshot(browser)
        assert browser.execute_script("return window.pykinViewer.frame") == 23
        assert (np.abs(orbited - shots[1]).max(-1) > 30).sum() > 1000
        ActionChains(browser).scroll_to_element(canvas).scroll_by_amount(0, 400).perform()
        assert (np.abs(_screenshot(browser) - orbited).max(-1) > 30).sum() > 1000
        browser.find_element(By.ID, "play").click()
        played = browser.execute_async_script(
            "const done = arguments[arguments.length - 1]; setTimeout(() => done(window.pykinViewer.frame), 400)"
        )
        browser.execute_script("window.pykinViewer.pause()")
        assert played != 23
        # The page's decoded vertices are the body model's, to half the 0.2 mm grid step.
        decoded = np.array(browser.execute_script("return window.pykinViewer.framePositions(17)")).reshape(-1, 3)
        np.testing.assert_allclose(decoded, _forward_vertices(anny_body, motions["walk"])[17], atol=1.05e-4)
        selected = browser.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "window.pykinViewer.select('long reach').then(() => done([window.pykinViewer.frameCount, window.pykinViewer.error]))"
        )
        assert selected == [16, None]
        decoded = np.array(browser.execute_script("return window.pykinViewer.framePositions(15)")).reshape(-1, 3)
        np.testing.assert_allclose(decoded, _forward_vertices(anny_body, motions["long reach"])[15], atol=1.05e-4)
        errors = [entry for entry in browser.get_log("browser") if entry["level"] == "SEVERE"]
        assert errors == []
    finally:
        browser.quit()


# ---- the CPU rasteriser ----------------------------------------------------------------------


def test_rasteriser_sees_what_trimesh_rays_hit():
    """Each pixel's nearest triangle, against trimesh's ray casting through the pixel centres."""
    scene = trimesh.util.concatenate(
        [
            trimesh.creation.icosphere(subdivisions=2, radius=0.5),
            trimesh.creation.box((0.6, 0.6, 0.6)).apply_translation((0.5, 0.3, 0.2)),
            trimesh.creation.box((3.0, 3.0, 0.05)).apply_translation((0, 0, -0.6)),
        ]
    )
    camera = Camera(eye=np.array([2.5, -3.0, 1.6]), target=np.zeros(3), fov_y=np.pi / 4, size=(96, 72))
    faces = len(scene.faces)
    # Face ids as colours, unlit: the image is the face-id map.
    ids = np.arange(faces)
    colors = np.stack([ids % 256, ids // 256, np.full(faces, 255)], 1) / 255.0
    canvas = Canvas(camera, background=(0, 0, 0)).draw(scene.vertices, scene.faces, colors, lit=np.zeros(faces, bool))
    image = canvas.image().reshape(-1, 3).astype(np.int64)
    drawn = np.where(image[:, 2] == 255, image[:, 0] + 256 * image[:, 1], -1)

    width, height = camera.size
    focal = 0.5 * height / np.tan(camera.fov_y / 2)
    px, py = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    local = np.stack([(px - width / 2) / focal, -(py - height / 2) / focal, -np.ones_like(px)], -1).reshape(-1, 3)
    directions = local @ camera.axes()
    hit_faces, hit_rays, locations = trimesh.ray.ray_triangle.RayMeshIntersector(scene).intersects_id(
        np.repeat(camera.eye[None], len(directions), 0), directions, multiple_hits=False, return_locations=True
    )
    expected = np.full(len(directions), -1)
    expected[hit_rays] = hit_faces
    assert (expected >= 0).sum() > 2000 and (expected == -1).sum() > 500
    agree = (drawn == expected).mean()
    assert agree > 0.99, f"only {agree:.3f} of the pixels show the triangle the ray hits"


def test_ground_is_drawn_under_the_scene_only_where_visible():
    camera = Camera(eye=np.array([0.0, -4.0, 2.0]), target=np.array([0.0, 0.0, 0.5]), fov_y=np.pi / 4, size=(64, 48))
    canvas = Canvas(camera).draw_ground(np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    seen = canvas.inverse_depth > 0
    assert 0.1 < seen.mean() < 0.9
    # Its depth is the distance along the view axis to the plane z = 0.
    rows, cols = np.divmod(np.flatnonzero(seen), 64)
    assert np.all(1 / canvas.inverse_depth[seen] > 3.0) and np.all(rows >= rows.min())


def test_culling_the_closed_body_changes_no_pixel(anny_body, motions):
    renderer = MotionRenderer(motion_meshes(motions["walk"], anny_body), (200, 150))
    assert renderer.cull_body  # Anny's mesh is closed and wound outward
    culled = [renderer.frame(t) for t in (0, 12, 23)]
    renderer.cull_body = False
    for t, image in zip((0, 12, 23), culled):
        np.testing.assert_array_equal(image, renderer.frame(t))


# ---- the video and the strip -----------------------------------------------------------------


def test_video_is_an_mp4_ffmpeg_reads_back(anny_body, motions, tmp_path):
    import imageio_ffmpeg

    motion = motions["walk"]
    path = write_video(motion, tmp_path / "walk.mp4", anny_body, size=(320, 240))
    assert path == tmp_path / "walk.mp4"
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    frames = np.stack([np.frombuffer(frame, np.uint8).reshape(240, 320, 3) for frame in reader]).astype(np.float64)
    assert meta["size"] == (320, 240) and meta["fps"] == pytest.approx(30.0) and len(frames) == motion.length
    assert frames.reshape(len(frames), -1).std(1).min() > 10
    assert np.abs(frames[0] - frames[-1]).mean() > 1.0
    # The encoded frames are the renderer's to within the codec's loss.
    rendered = MotionRenderer(motion_meshes(motion, anny_body), (320, 240), yaw=side_view_yaw(motion)).frame(10).astype(np.float64)
    assert np.abs(frames[10] - rendered).mean() < 4.0


def test_video_falls_back_to_gif_without_an_encoder(anny_body, motions, tmp_path, monkeypatch):
    from PIL import Image, ImageSequence

    motion = motions["long reach"]
    monkeypatch.setattr(video_module, "ffmpeg_path", lambda: None)  # as on a machine without ffmpeg
    path = write_video(motion, tmp_path / "reach.mp4", anny_body, fps=10, size=(160, 120))
    assert path == tmp_path / "reach.gif" and not (tmp_path / "reach.mp4").exists()
    with Image.open(path) as gif:
        frames = [np.asarray(frame.convert("RGB"), np.float64) for frame in ImageSequence.Iterator(gif)]
        assert gif.info["duration"] == 100
    assert len(frames) == motion.length and frames[0].shape == (120, 160, 3)
    assert min(frame.std() for frame in frames) > 10 and np.abs(frames[0] - frames[-1]).mean() > 1.0


def test_video_refuses_bad_requests(anny_body, motions, tmp_path):
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        write_video(motions["walk"], tmp_path / "walk.avi", anny_body)
    with pytest.raises(ValueError, match="even integers"):
        write_video(motions["walk"], tmp_path / "walk.mp4", anny_body, size=(321, 240))
    with pytest.raises(ValueError, match="fps"):
        write_video(motions["walk"], tmp_path / "walk.mp4", anny_body, fps=0)


def test_strip_shows_the_body_at_each_instant(anny_body, motions, tmp_path):
    from PIL import Image

    path = draw_strip(motions["walk"], tmp_path / "strip.png", anny_body, frames=4)
    image = np.asarray(Image.open(path).convert("RGB"), np.float64)
    side = video_module._PANEL
    assert image.shape == (side, 4 * side, 3)
    panels = [image[:, k * side : (k + 1) * side] for k in range(4)]
    for panel in panels:
        blue = (panel[..., 2] > panel[..., 0] + 40) & (panel[..., 2] > 150)
        assert panel.std() > 10 and blue.sum() > 300
    assert all(np.abs(a - b).mean() > 0.5 for a, b in zip(panels[:-1], panels[1:]))
    with pytest.raises(ValueError, match="frames"):
        draw_strip(motions["walk"], tmp_path / "strip.png", anny_body, frames=0)
