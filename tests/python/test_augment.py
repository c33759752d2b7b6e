"""Mirror augmentation (crocodvo.augment): the mirrored pair is the same geometry, exactly."""
import pytest
import torch

from crocodvo import synthetic
from crocodvo.augment import mirror_draw, mirror_intrinsics, mirror_pairs, mirror_pose
from crocodvo.data import PairDataset, load_tum_sequence
from crocodvo.geometry import pose6_to_matrix
from crocodvo.losses import pair_loss
from crocodvo.warp import project, transform_points


def test_mirrored_point_projects_to_the_mirrored_column():
    g = torch.Generator().manual_seed(3)
    width = 37
    K = torch.tensor([[[41.0, 0.0, 12.3], [0.0, 40.0, 9.1], [0.0, 0.0, 1.0]]])  # cx off centre
    X = torch.rand(1, 3, 11, generator=g) * torch.tensor([[[2.0], [2.0], [3.0]]]) + torch.tensor([[[-1.0], [-1.0], [0.5]]])
    uv, _ = project(X, K)
    uv_m, _ = project(X * torch.tensor([[[-1.0], [1.0], [1.0]]]), mirror_intrinsics(K, width))
    assert torch.allclose(uv_m[:, 0], (width - 1) - uv[:, 0], atol=1e-5)
    assert torch.allclose(uv_m[:, 1], uv[:, 1], atol=1e-5)


def test_mirrored_pose_moves_mirrored_points():
    g = torch.Generator().manual_seed(5)
    T = pose6_to_matrix(torch.randn(4, 6, generator=g) * 0.3)
    X = torch.randn(4, 3, 9, generator=g)
    F = torch.tensor([[[-1.0], [1.0], [1.0]]])
    moved_then_mirrored = transform_points(T, X) * F
    mirrored_then_moved = transform_points(mirror_pose(T), X * F)
    assert torch.allclose(moved_then_mirrored, mirrored_then_moved, atol=1e-6)
    assert torch.allclose(mirror_pose(mirror_pose(T)), T, atol=1e-7)
    assert torch.allclose(torch.linalg.det(mirror_pose(T)[:, :3, :3]), torch.ones(4), atol=1e-6)


@pytest.fixture(scope="module")
def rendered_pair(tmp_path_factory):
    root = tmp_path_factory.mktemp("mirror")
    synthetic.generate_sequence(str(root / "seq"), 4, 64, 48, seed=17, supersample=1)
    seq = load_tum_sequence(str(root / "seq"))
    ds = PairDataset([seq], 64, 48, strides=(3,), with_depth=True)
    it = ds[0]
    _, i, _ = ds.pairs[0]
    dprev = torch.from_numpy(seq.read_depth(i))[None, None]
    # Cut columns off the left so the principal point is off centre and the width odd: a mirror
    # about the image centre instead of cx -> W - 1 - cx would then be caught.
    cut = 5
    crop = lambda x: x[..., cut:]
    K = it["K"][None].clone()
    K[:, 0, 2] -= cut
    return (crop(it["cur"][None]), crop(it["prev"][None]), crop(it["depth_cur"][None]), crop(dprev), K,
            it["pose_prev_cur"][None])


def _loss(cur, prev, dcur, dprev, K, T):
    return pair_loss(cur, prev, dcur, dprev, T, torch.linalg.inv(T), K)


def test_loss_of_the_mirrored_pair_is_the_loss_of_the_pair(rendered_pair):
    cur, prev, dcur, dprev, K, T = rendered_pair
    assert cur.shape[-1] % 2 == 1 and abs(K[0, 0, 2] - (cur.shape[-1] - 1) / 2) > 2
    mc, mp, mK, mT = mirror_pairs(torch.tensor([True]), cur, prev, K, T)
    plain = _loss(cur, prev, dcur, dprev, K, T)
    mirrored = _loss(mc, mp, dcur.flip(-1), dprev.flip(-1), mK, mT)
    for key in ("loss", "photometric", "geometric", "smoothness", "valid_fraction"):
        assert mirrored[key].item() == pytest.approx(plain[key].item(), rel=2e-5, abs=1e-7), key
    # The check can fail: the mirrored images with the pose left as it was (a wrong mirror) give
    # a clearly different loss. (A wrong cx hardly changes this loss, the same K back-projecting
    # and projecting; test_mirrored_point_projects_to_the_mirrored_column checks cx.)
    wrong_pose = _loss(mc, mp, dcur.flip(-1), dprev.flip(-1), mK, T)
    assert wrong_pose["photometric"].item() > 1.2 * plain["photometric"].item()


def test_mirror_pairs_touches_only_the_chosen_pairs():
    g = torch.Generator().manual_seed(9)
    cur, prev = torch.rand(3, 3, 7, 9, generator=g), torch.rand(3, 3, 7, 9, generator=g)
    K = torch.tensor([[30.0, 0, 3.5], [0, 30.0, 3.0], [0, 0, 1]]).repeat(3, 1, 1)
    T = pose6_to_matrix(torch.randn(3, 6, generator=g) * 0.2)
    which = torch.tensor([True, False, True])
    c, p, k, t = mirror_pairs(which, cur, prev, K, T)
    assert torch.equal(c[1], cur[1]) and torch.equal(p[1], prev[1]) and torch.equal(k[1], K[1]) and torch.equal(t[1], T[1])
    for b in (0, 2):
        assert torch.equal(c[b], cur[b].flip(-1)) and torch.equal(p[b], prev[b].flip(-1))
        assert k[b, 0, 2].item() == pytest.approx(8 - 3.5)
        assert torch.allclose(t[b], mirror_pose(T[b:b + 1])[0])
    assert mirror_pairs(which, cur, prev, K, None)[3] is None
    with pytest.raises(ValueError):
        mirror_pairs(torch.tensor([True]), cur, prev, K, T)


def test_mirror_draw_is_seeded_and_leaves_the_global_generator_alone():
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a = mirror_draw(0.5, 64, seed=1, step=7, rank=0)
    assert torch.equal(torch.get_rng_state(), before)
    assert torch.equal(a, mirror_draw(0.5, 64, seed=1, step=7, rank=0))
    assert not torch.equal(a, mirror_draw(0.5, 64, seed=1, step=8, rank=0))
    assert not torch.equal(a, mirror_draw(0.5, 64, seed=1, step=7, rank=1))
    assert 16 < int(a.sum()) < 48
    assert not mirror_draw(0.0, 64, 1, 7, 0).any() and mirror_draw(1.0, 64, 1, 7, 0).all()
    with pytest.raises(ValueError):
        mirror_draw(1.5, 4, 0, 0, 0)
