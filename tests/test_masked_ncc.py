"""The FFT masked NCC (stages.masked_ncc) against OpenCV's masked matchTemplate, which it replaces."""
import cv2
import numpy as np
import pytest

from stages.masked_ncc import MaskedNCC


def _scene(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((200, 240, 3)) * 255).astype(np.uint8), (5, 5), 0)
    img[80:130, 60:120] = (120, 80, 40)  # a flat patch: no mean-free score there
    return img


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scores_equal_opencv_masked_match_template(seed):
    img = _scene(seed)
    ncc = MaskedNCC(img)
    rng = np.random.default_rng(10 + seed)
    for _ in range(6):
        h, w = rng.integers(6, 70, 2)
        y, x = rng.integers(0, img.shape[0] - h), rng.integers(0, img.shape[1] - w)
        t = img[y:y + h, x:x + w].copy()
        m = np.zeros((h, w), np.uint8)
        cv2.ellipse(m, (int(w) // 2, int(h) // 2), (max(int(w) // 2 - 1, 1), max(int(h) // 2 - 1, 1)), 30, 0, 360, 255, -1)
        ccoeff, ccorr = ncc(t, m)
        want_coeff = cv2.matchTemplate(img, t, cv2.TM_CCOEFF_NORMED, mask=m)
        want_corr = cv2.matchTemplate(img, t, cv2.TM_CCORR_NORMED, mask=m)
        assert ccoeff.shape == want_coeff.shape == (img.shape[0] - h + 1, img.shape[1] - w + 1)
        assert np.array_equal(np.isfinite(ccoeff), np.isfinite(want_coeff))  # flat windows: NaN in both
        f = np.isfinite(want_coeff)
        assert np.abs(ccoeff[f] - want_coeff[f]).max() < 2e-5
        assert np.abs(ccorr - want_corr).max() < 2e-5
        if f[y, x]:  # the template's own place scores 1 (unless it lies on the flat patch)
            assert ccoeff[y, x] == pytest.approx(1.0, abs=1e-4)
            assert np.unravel_index(np.nanargmax(ccoeff), ccoeff.shape) == (y, x)


@pytest.mark.parametrize("seed", [0, 1])
def test_opencv_and_scipy_transforms_give_the_same_scores(seed):
    """The default transforms (OpenCV's packed real DFT) against SciPy's real FFTs, the implementation before:
    the same scores to float64 rounding, the same NaN windows and the same best placement."""
    img = _scene(seed)
    fast, before = MaskedNCC(img), MaskedNCC(img, transforms="scipy")
    rng = np.random.default_rng(20 + seed)
    for _ in range(4):
        h, w = rng.integers(8, 80, 2)
        y, x = rng.integers(0, img.shape[0] - h), rng.integers(0, img.shape[1] - w)
        t = np.ascontiguousarray(np.rot90(img[y:y + h, x:x + w]))  # not the image's own patch
        m = np.zeros(t.shape[:2], np.uint8)
        cv2.ellipse(m, (t.shape[1] // 2, t.shape[0] // 2), (t.shape[1] // 2 - 1, t.shape[0] // 2 - 1), 0, 0, 360, 255, -1)
        for a, b in zip(fast(t, m), before(t, m)):
            assert np.array_equal(np.isnan(a), np.isnan(b))
            assert np.nanmax(np.abs(a - b)) < 1e-12
            assert np.nanargmax(a) == np.nanargmax(b)
    with pytest.raises(ValueError, match="transforms must be one of"):
        MaskedNCC(img, transforms="fftw")


def test_grey_image_and_bad_templates():
    img = cv2.cvtColor(_scene(), cv2.COLOR_RGB2GRAY)
    ncc = MaskedNCC(img)
    t = img[20:40, 30:60].copy()
    m = np.full(t.shape, 255, np.uint8)
    ccoeff, _ = ncc(t, m)
    assert np.allclose(ccoeff, cv2.matchTemplate(img, t, cv2.TM_CCOEFF_NORMED, mask=m), atol=2e-5, equal_nan=True)
    with pytest.raises(ValueError, match="channels"):
        ncc(np.zeros((5, 5, 3), np.uint8), np.ones((5, 5)))
    with pytest.raises(ValueError, match="larger than the image"):
        ncc(np.zeros((300, 5), np.uint8), np.ones((300, 5)))
    with pytest.raises(ValueError, match="no pixel"):
        ncc(t, np.zeros(t.shape, np.uint8))


def test_template_search_finds_a_rotated_scaled_copy():
    """Grounding's search over rotations and scales (``stages.matching.template_search``, on these scores):
    a textured patch pasted rotated by 30 deg and scaled 1.25 into a plain frame is found there, best first."""
    from stages.matching import ClassicalParams, apply_homography, template_search

    rng = np.random.default_rng(3)
    tmpl = cv2.GaussianBlur((rng.random((24, 32, 3)) * 255).astype(np.uint8), (3, 3), 0)
    mask = np.full(tmpl.shape[:2], 255, np.uint8)
    image = cv2.GaussianBlur((rng.random((160, 200, 3)) * 60 + 100).astype(np.uint8), (7, 7), 0)
    centre = np.array([120.0, 70.0])
    M = cv2.getRotationMatrix2D((15.5, 11.5), 30.0, 1.25)
    M[:, 2] += centre - np.array([15.5, 11.5])
    warped = cv2.warpAffine(tmpl, M, image.shape[1::-1], flags=cv2.INTER_LINEAR)
    inside = cv2.warpAffine(mask, M, image.shape[1::-1], flags=cv2.INTER_NEAREST) > 0
    image[inside] = warped[inside]
    found = template_search(tmpl, mask, image, ClassicalParams())
    score, W = found[0]
    assert score > 0.8 and all(0 < s <= score for s, _ in found)
    assert np.linalg.norm(apply_homography(W, np.array([[15.5, 11.5]]))[0] - centre) < 1.5
    assert np.degrees(np.arctan2(-W[1, 0], W[0, 0])) == pytest.approx(30.0, abs=0.1)  # the 15-deg grid's 30
    assert np.hypot(W[0, 0], W[1, 0]) == pytest.approx(1.25, abs=1e-6)


def test_template_search_gives_no_placement_without_evidence():
    """Where no rotation scores above 0 (a flat frame: no mean-free score anywhere) there is no placement, not
    one wherever an arg-max broke a tie."""
    from stages.matching import ClassicalParams, template_search

    rng = np.random.default_rng(4)
    tmpl = cv2.GaussianBlur((rng.random((24, 32, 3)) * 255).astype(np.uint8), (3, 3), 0)
    flat = np.full((160, 200, 3), (90, 120, 60), np.uint8)
    assert template_search(tmpl, np.full(tmpl.shape[:2], 255, np.uint8), flat, ClassicalParams()) == []


def test_a_lone_template_reports_its_placements_elsewhere_apart_from_the_best():
    """``template_search_places`` without rotation: a patch pasted at three places, one of them dimmed and one
    under noise, gives the clean copy first (as ``template_search`` does) and the two others among the
    placements elsewhere, each at least the template's radius from the better ones."""
    from stages.matching import ClassicalParams, apply_homography, template_search, template_search_places

    rng = np.random.default_rng(5)
    tmpl = cv2.GaussianBlur((rng.random((16, 16, 3)) * 255).astype(np.uint8), (3, 3), 0)
    mask = np.full(tmpl.shape[:2], 255, np.uint8)
    image = cv2.GaussianBlur((rng.random((160, 240, 3)) * 60 + 100).astype(np.uint8), (7, 7), 0)
    corners = {"clean": (20, 30), "dim": (120, 100), "noisy": (190, 40)}
    for name, (x, y) in corners.items():
        patch = tmpl.astype(float)
        if name == "dim":
            patch = patch * 0.8 + 20
        if name == "noisy":
            patch = patch + rng.normal(0, 25, patch.shape)
        image[y:y + 16, x:x + 16] = np.clip(patch, 0, 255).astype(np.uint8)
    p = ClassicalParams()
    found, elsewhere = template_search_places(tmpl, mask, image, p, rotate=False, elsewhere=4)
    assert [s for s, _ in found] == [s for s, _ in template_search(tmpl, mask, image, p, rotate=False)]
    centre = lambda W: apply_homography(W, np.array([[7.5, 7.5]]))[0]  # noqa: E731
    assert np.linalg.norm(centre(found[0][1]) - np.add(corners["clean"], 7.5)) < 1.5
    assert 0 < len(elsewhere) <= 4 and all(0 < s <= found[0][0] for s, _ in elsewhere)
    places = [centre(W) for _, W in elsewhere]
    for name in ("dim", "noisy"):
        assert min(np.linalg.norm(c - np.add(corners[name], 7.5)) for c in places) < 1.5, name
    everything = [centre(found[0][1])] + places
    radius = np.sqrt(mask.astype(bool).sum() / np.pi) * max(p.scales)
    assert min(np.linalg.norm(a - b) for i, a in enumerate(everything) for b in everything[i + 1:]) >= radius
    assert template_search_places(tmpl, mask, image, p, rotate=False)[1] == []  # none unless asked
