"""dvo_run --cloud (docs/EVALUATION.md, "dvo_run"): binary PLY point clouds of the depth, moved into
the world by the trajectory, coloured by the image, read back here with NumPy alone.

On data/sample_stream (160x128, the model's size, so the colours are the images' own pixels):
every point of frame k, taken back into camera k by the inverse of its trajectory pose, projects
onto a pixel centre of frame k with the depth dvo_run wrote for that pixel and that pixel's
colour; the merged cloud is the per-frame clouds in order; the voxel-merged cloud has one point
per occupied voxel of the raw cloud.
"""
import os
import subprocess

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
BUILD = os.environ.get("DVO_BUILD_DIR", os.path.join(ROOT, "build"))
DVO_RUN = os.path.join(BUILD, "tools", "dvo_run")
MODEL = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.dvo")
SAMPLE = os.path.join(ROOT, "data", "sample_stream")
K = (114.251841, 114.251841, 79.5, 63.5)  # data/sample_stream/intrinsics.txt, at 160x128
EVERY = 5


def read_ply(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    assert header[:2] == ["ply", "format binary_little_endian 1.0"], header
    n = int(next(l for l in header if l.startswith("element vertex")).split()[2])
    props = [l.split()[1:] for l in header if l.startswith("property")]
    assert props == [["float", "x"], ["float", "y"], ["float", "z"], ["uchar", "red"], ["uchar", "green"],
                     ["uchar", "blue"]], props
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    assert len(data) - end == n * dt.itemsize, "the vertex data is not exactly N packed 15-byte vertices"
    return np.frombuffer(data, dt, count=n, offset=end)


def quaternion_matrix(tx, ty, tz, qx, qy, qz, qw):
    q = np.array([qw, qx, qy, qz]) / np.linalg.norm([qw, qx, qy, qz])
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, (tx, ty, tz)
    return T


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from conftest import require_file
    require_file(DVO_RUN, "dvo_run")
    out = tmp_path_factory.mktemp("cloud")
    r = subprocess.run([DVO_RUN, "--model", MODEL, "--input", SAMPLE, "--out", str(out), "--pose-refine", "--quiet",
                        "--cloud", str(out / "cloud.ply"), "--cloud-every", str(EVERY), "--cloud-frames",
                        str(out / "frames")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "point cloud" in r.stdout
    return out


def test_every_point_projects_back_onto_its_pixel_with_its_depth_and_colour(run):
    from PIL import Image
    rgb_names = [l.split()[1] for l in open(os.path.join(SAMPLE, "rgb.txt")) if l.strip() and not l.startswith("#")]
    poses = [quaternion_matrix(*map(float, l.split()[1:])) for l in open(run / "trajectory.txt")
             if not l.startswith("#")]
    fx, fy, cx, cy = K
    frames = sorted(os.listdir(run / "frames"))
    assert frames == [f"{i:06d}.ply" for i in range(0, len(poses), EVERY)]
    for name in frames:
        i = int(name[:6])
        p = read_ply(run / "frames" / name)
        world = np.stack([p["x"], p["y"], p["z"], np.ones(len(p))], 1).astype(np.float64)
        cam = (np.linalg.inv(poses[i]) @ world.T).T
        u = fx * cam[:, 0] / cam[:, 2] + cx
        v = fy * cam[:, 1] / cam[:, 2] + cy
        ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
        assert np.abs(u - ui).max() < 2e-3 and np.abs(v - vi).max() < 2e-3, name
        depth = np.asarray(Image.open(run / "depth" / f"{i:06d}.png")).astype(np.float64) / 256.0
        valid = depth > 0
        assert len(p) == valid.sum(), name  # one point per pixel with a depth
        assert np.abs(cam[:, 2] - depth[vi, ui]).max() <= 0.5 / 256 + 1e-4 * depth.max(), name
        img = np.asarray(Image.open(os.path.join(SAMPLE, rgb_names[i])).convert("RGB"))
        np.testing.assert_array_equal(np.stack([p["r"], p["g"], p["b"]], 1), img[vi, ui])
        # Pixels in row-major order: the cloud covers every valid pixel once.
        assert len(np.unique(vi * 1000 + ui)) == len(p)


def test_the_merged_cloud_is_the_frames_clouds_in_order(run):
    merged = read_ply(run / "cloud.ply")
    parts = [read_ply(run / "frames" / n) for n in sorted(os.listdir(run / "frames"))]
    np.testing.assert_array_equal(merged, np.concatenate(parts))


def test_voxel_merging_keeps_one_point_per_occupied_voxel(run, tmp_path):
    voxel = 0.05
    r = subprocess.run([DVO_RUN, "--model", MODEL, "--input", SAMPLE, "--out", str(tmp_path), "--pose-refine",
                        "--quiet", "--cloud", str(tmp_path / "v.ply"), "--cloud-every", str(EVERY),
                        "--cloud-voxel", str(voxel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    raw, merged = read_ply(run / "cloud.ply"), read_ply(tmp_path / "v.ply")
    cells = lambda c: np.floor(np.stack([c["x"], c["y"], c["z"]], 1).astype(np.float64) / voxel).astype(np.int64)
    raw_cells = cells(raw)
    assert len(merged) == len(np.unique(raw_cells, axis=0)) < len(raw)
    # Each merged point is the mean of its voxel's points: inside that voxel.
    assert len(np.unique(cells(merged), axis=0)) == len(merged)


@pytest.mark.parametrize("args,status,message", [
    (["--cloud", "c.ply", "--cloud-every", "0"], 2, "--cloud-every must be at least 1"),
    (["--cloud", "c.ply", "--cloud-voxel", "-1"], 2, "--cloud-voxel"),
    (["--cloud-frames", "d"], 2, "--cloud-frames goes with --cloud"),
])
def test_bad_cloud_options_are_refused(tmp_path, args, status, message):
    from conftest import require_file
    require_file(DVO_RUN, "dvo_run")
    r = subprocess.run([DVO_RUN, "--model", MODEL, "--input", SAMPLE, "--out", str(tmp_path), *args],
                       capture_output=True, text=True, timeout=120, cwd=str(tmp_path))
    assert r.returncode == status and message in r.stderr, (r.returncode, r.stderr)


def test_a_cloud_needs_intrinsics(tmp_path):
    from conftest import require_file
    from PIL import Image
    require_file(DVO_RUN, "dvo_run")
    folder = tmp_path / "frames"  # a plain folder: no intrinsics.txt
    folder.mkdir()
    for name in sorted(os.listdir(os.path.join(SAMPLE, "rgb")))[:2]:
        Image.open(os.path.join(SAMPLE, "rgb", name)).save(folder / name)
    r = subprocess.run([DVO_RUN, "--model", MODEL, "--input", str(folder), "--out", str(tmp_path / "out"),
                        "--cloud", str(tmp_path / "c.ply")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "--cloud needs the camera intrinsics" in r.stderr, r.stderr


def distance_to_scene(points, scene):
    """Each point's distance to the nearest surface of the generated room: its six faces and its
    boxes (axis-aligned; a point inside a box is at the distance to its nearest face)."""
    def to_box_surface(p, lo, hi):
        outside = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0), axis=1)
        inside = np.minimum((p - lo).min(1), (hi - p).min(1))
        return np.where(outside > 0, outside, np.maximum(inside, 0))

    lo, hi = scene.room_min, scene.room_max
    # Inside the room the nearest face is the nearest of the six planes; outside, the box distance.
    d = np.where(((points >= lo) & (points <= hi)).all(1),
                 np.minimum((points - lo).min(1), (hi - points).min(1)), to_box_surface(points, lo, hi))
    for b in scene.boxes:
        d = np.minimum(d, to_box_surface(points, b.bmin, b.bmax))
    return d


def test_points_lie_on_the_generated_rooms_surfaces_within_the_depth_error(run):
    """data/sample_stream is synthetic.make_scene(7): its room and boxes are known planes. Frame 0's
    cloud, scaled to metres by the depth's median ratio to the ground truth and put in the room's
    world by the ground-truth pose of frame 0, lies on them: a point's distance to the nearest
    surface is at most its distance to the true surface point on its ray, so the median of that
    distance over the range is at most the median relative depth error (from the depth PNGs,
    independently). The same cloud without the pose, or at another scale, is far off."""
    from PIL import Image
    from crocodvo import synthetic
    scene = synthetic.make_scene(7)
    gt_rows = [l.split() for l in open(os.path.join(SAMPLE, "groundtruth.txt")) if l.strip() and not l.startswith("#")]
    T0 = quaternion_matrix(*map(float, gt_rows[0][1:]))
    depth_names = [l.split()[1] for l in open(os.path.join(SAMPLE, "depth.txt")) if l.strip() and not l.startswith("#")]
    gt = np.asarray(Image.open(os.path.join(SAMPLE, depth_names[0]))).astype(np.float64) / 5000.0
    pred = np.asarray(Image.open(run / "depth" / "000000.png")).astype(np.float64) / 256.0
    valid = (gt > 0) & (pred > 0)
    s = np.median(gt[valid]) / np.median(pred[valid])
    rel_err = np.median(np.abs(s * pred[valid] - gt[valid]) / gt[valid])
    p = read_ply(run / "frames" / "000000.ply")
    cam = np.stack([p["x"], p["y"], p["z"]], 1).astype(np.float64) * s
    world = (T0[:3, :3] @ cam.T).T + T0[:3, 3]
    rng = np.linalg.norm(cam, axis=1)
    on_surface = np.median(distance_to_scene(world, scene) / rng)
    assert on_surface <= rel_err, (on_surface, rel_err)
    # What the check can tell: at 1.5x the scale, or with the camera pitched by 15 degrees, the
    # points leave the surfaces (a shift of the camera alone does not tell: in a box room most
    # points stay near some face).
    wrong_scale = (T0[:3, :3] @ (1.5 * cam).T).T + T0[:3, 3]
    assert np.median(distance_to_scene(wrong_scale, scene) / (1.5 * rng)) > 2 * on_surface
    pitch = synthetic.rot_x(np.radians(15.0))
    wrong_pitch = (T0[:3, :3] @ pitch @ cam.T).T + T0[:3, 3]
    assert np.median(distance_to_scene(wrong_pitch, scene) / rng) > 2 * on_surface
