"""The objects' layout learnt from demonstrations (stages.layout) and the joined shape of objects that keep
their places relative to each other: synthetic scenes with known answers."""
import numpy as np
from scipy.spatial.transform import Rotation

from stages.layout import layout_prior, rigid_groups, shapes_with_groups
from stages.shapes import complete, object_shapes

NAMES = ["rack/a", "rack/b", "rack/c", "near/a", "near/b", "near/c", "book/a", "book/b", "book/c"]
# object points in a rack frame: the rack and the book standing in it rigid together, the loose book anywhere
RACK = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.1, 0.05, 0.02]])
NEAR = np.array([[0.05, 0.02, 0.1], [0.05, 0.1, 0.1], [0.05, 0.06, 0.2]])
BOOK = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.15]])


def _demo(rng: np.random.Generator) -> np.ndarray:
    """(9, 3) one demonstration's points in its own camera frame, with 2 mm of noise."""
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.uniform(-1, 1, 3)
    Rb = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
    book = BOOK @ Rb.T + np.r_[rng.uniform(0.2, 0.6, 2), 0.0]  # loose: 20-60 cm from the rack
    P = np.concatenate([RACK, NEAR, book]) @ R.T + t
    return P + rng.normal(0, 0.002, P.shape)


def test_the_prior_finds_the_objects_that_keep_their_places_and_their_distance():
    rng = np.random.default_rng(0)
    prior = layout_prior(np.stack([_demo(rng) for _ in range(60)]), NAMES)
    assert prior.objects == ("rack", "near", "book")
    i, j = prior.objects.index("rack"), prior.objects.index("near")
    assert abs(prior.median_m[i, j] - np.linalg.norm(RACK.mean(0) - NEAR.mean(0))) < 0.002
    assert prior.spread_m[i, j] == 0.01  # the floor: the true spread is the points' noise
    assert prior.spread_m[i, prior.objects.index("book")] > 0.05
    assert rigid_groups(prior) == [("rack", "near")]  # in the prior's order


def test_the_joined_shape_puts_back_a_whole_object_matched_elsewhere():
    rng = np.random.default_rng(1)
    P = np.stack([_demo(rng) for _ in range(40)])
    shapes = shapes_with_groups(P, NAMES)
    assert list(shapes) == ["rack", "near", "book", "rack+near"]  # the group after each object's own
    truth = _demo(rng)
    seen = truth.copy()
    seen[0:3] += [0.45, -0.2, 0.0]  # the rack's three points matched on a look-alike 49 cm away, consistent among themselves
    own_only, _, _ = complete(seen, np.ones(9), object_shapes(P, NAMES))
    assert np.linalg.norm(own_only[0:3] - truth[0:3], axis=1).min() > 0.4  # its own shape cannot tell
    done, replaced, _ = complete(seen, np.ones(9), shapes)
    assert replaced[0:3].all() and not replaced[3:6].any()
    assert np.linalg.norm(done[0:6] - truth[0:6], axis=1).max() < 0.01
    assert np.allclose(done[6:], own_only[6:])  # the loose book is left to its own shape


def test_a_group_placed_either_side_mirrored_keeps_its_distances_but_gets_no_joined_shape():
    rng = np.random.default_rng(2)
    demos = []
    for k in range(40):
        P = _demo(rng)
        if k % 2:  # the book on the other side of the rack: the same distances, the layout mirrored
            c = P[0:3].mean(0)
            n = np.cross(P[1] - P[0], P[2] - P[0])
            n /= np.linalg.norm(n)
            P[3:6] -= 2 * np.outer((P[3:6] - c) @ n, n)
        demos.append(P)
    P = np.stack(demos)
    assert rigid_groups(layout_prior(P, NAMES)) == [("rack", "near")]
    assert list(shapes_with_groups(P, NAMES)) == ["rack", "near", "book"]
