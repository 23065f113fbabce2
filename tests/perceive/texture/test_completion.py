"""Each completion stage on a case with a known answer, the Poisson solver against an analytic
solution, SSIM/PSNR on hand cases, fusion picking the best view."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.texture.metrics import psnr, ssim
from core.types import PART_NAMES
from perceive.texture.api import complete_state, state_to_texture, texture_to_state
from perceive.texture.complete import (
    EMPTY,
    PART,
    PRIOR,
    SYMMETRIC,
    VISIBLE,
    CompletionConfig,
    TexelState,
    part_completion,
    poisson_fill,
    prior_completion,
    symmetric_completion,
)
from perceive.texture.fuse import fuse_textures, fuse_visible
from perceive.texture.layout import TexelLayout, graph_laplacian, texel_layout


@pytest.fixture(scope="module")
def template():
    from perceive.vehicle_model import load_default_model

    return load_default_model().template


@pytest.fixture(scope="module")
def layout(template):
    return texel_layout(template)


def _prior(template, layout):
    return np.asarray(template.prior_atlas, np.float64)[layout.rows, layout.cols]


def _state(n):
    return TexelState(np.zeros((n, 3)), np.zeros(n), np.zeros(n, np.uint8))


def test_layout_mirror_is_an_involution_between_mirror_parts(template, layout):
    ok = layout.mirror >= 0
    assert ok.mean() > 0.99
    i = np.flatnonzero(ok)
    assert (layout.mirror[layout.mirror[i]] == i).mean() > 0.999
    assert np.all(np.asarray(template.mirror_part)[layout.part[i]] == layout.part[layout.mirror[i]])


def test_part_fill_recovers_constant_part_from_half_visible(template, layout):
    p = PART_NAMES.index("left_doors")
    sel = np.flatnonzero(layout.part == p)
    true = np.array([180.0, 40.0, 35.0])
    s = _state(len(layout.rows))
    # The front half of the door (lower column numbers) is seen, with the true colour everywhere.
    order = np.argsort(layout.cols[sel])
    vis = sel[order[: len(sel) // 2]]
    s.rgb[vis] = true
    s.confidence[vis] = 0.9
    s.source[vis] = VISIBLE
    out = part_completion(s, layout, _prior(template, layout))
    holes = np.setdiff1d(sel, vis)
    filled = holes[out.source[holes] == PART]
    # Every material of the door with enough seen texels is filled, and with the true colour.
    assert len(filled) > 0.9 * len(holes)
    assert np.abs(out.rgb[filled] - true).max() < 1.0
    assert np.all(out.confidence[filled] < 0.9)
    # Other parts stay empty.
    assert np.all(out.source[layout.part != p] == EMPTY)


def test_symmetric_copies_a_seen_left_door_onto_the_hidden_right_door(template, layout):
    n = len(layout.rows)
    left = np.flatnonzero(layout.part == PART_NAMES.index("left_doors"))
    right = np.flatnonzero(layout.part == PART_NAMES.index("right_doors"))
    # A symmetric true texture: a horizontal ramp along the car (vehicle x) on both doors.
    pts = np.asarray(template.mesh.vertices, np.float64)[np.asarray(template.mesh.faces)[layout.face]]
    x = np.einsum("nk,nkd->nd", layout.bary, pts)[:, 0]
    true = np.stack([100 + 30 * x, 80 + 10 * x, 60 - 5 * x], axis=1)
    s = _state(n)
    s.rgb[left] = true[left]
    s.confidence[left] = 0.8
    s.source[left] = VISIBLE
    for blend in (False, True):
        out = symmetric_completion(s, layout, CompletionConfig(blend_symmetric=blend))
        got = right[out.source[right] == SYMMETRIC]
        assert len(got) > 0.99 * len(right)
        # Up to the texel quantisation of the mirror lookup (x changes ~1.5 cm per texel).
        assert np.abs(out.rgb[got] - true[got]).mean() < 0.3
        assert np.abs(out.rgb[got] - true[got]).max() < 2.0
        assert np.allclose(out.confidence[got], 0.8 * 0.8)


def test_symmetric_mirror_beats_a_part_fill_but_not_a_visible_texel(layout):
    n = len(layout.rows)
    i = int(np.flatnonzero((layout.mirror >= 0) & (layout.part == PART_NAMES.index("left_doors")))[0])
    j = int(layout.mirror[i])
    s = _state(n)
    s.rgb[j] = (10, 20, 30)
    s.confidence[j] = 0.9
    s.source[j] = VISIBLE
    s.rgb[i] = (200, 200, 200)
    s.confidence[i] = 0.1
    s.source[i] = PART
    out = symmetric_completion(s, layout, CompletionConfig(blend_symmetric=False))
    assert out.source[i] == SYMMETRIC and np.allclose(out.rgb[i], (10, 20, 30))
    s.source[i] = VISIBLE
    out = symmetric_completion(s, layout, CompletionConfig(blend_symmetric=False))
    assert out.source[i] == VISIBLE and np.allclose(out.rgb[i], 200)


def _grid_layout(h: int, w: int) -> TexelLayout:
    rows, cols = np.mgrid[0:h, 0:w]
    rows, cols = rows.ravel(), cols.ravel()
    idx = (rows * w + cols)
    e = [np.stack([idx[cols < w - 1], idx[cols < w - 1] + 1], 1), np.stack([idx[rows < h - 1], idx[rows < h - 1] + w], 1)]
    edges = np.concatenate(e)
    n = h * w
    z = np.zeros(n, np.int64)
    return TexelLayout(size=max(h, w), rows=rows, cols=cols, index=idx.reshape(h, w), face=z,
                       bary=np.zeros((n, 3)), part=z, material=z, mirror=-np.ones(n, np.int64), edges=edges,
                       laplacian=graph_laplacian(edges, n), texel_m=0.01)


def test_poisson_fill_matches_the_analytic_solution():
    # Guidance: a prior with a known gradient (G = 2 r + 3 c, plus a texture term); boundary values
    # from a different field f = G + (a + b r + c c) (offset harmonic => the solution is exactly
    # G + that linear offset inside).
    h, w = 30, 40
    lay = _grid_layout(h, w)
    r, c = lay.rows.astype(float), lay.cols.astype(float)
    G = np.stack([2 * r + 3 * c + 5 * np.sin(0.7 * r) * np.cos(0.3 * c), r - c, 0 * r], axis=1)
    offset = np.stack([10 + 0.5 * r - 0.25 * c, -3 + 0.1 * c, 7 + 0 * r], axis=1)
    truth = G + offset
    unknown = (r > 0) & (r < h - 1) & (c > 0) & (c < w - 1)
    got = poisson_fill(lay, unknown, ~unknown, truth, G, eps=0.0)
    assert np.abs(got - truth[unknown]).max() < 1e-8
    # A harmonic but non-linear offset: x^2 - y^2 is harmonic for the 5-point Laplacian too.
    off2 = (0.01 * (r ** 2 - c ** 2))[:, None] * np.ones(3)
    got2 = poisson_fill(lay, unknown, ~unknown, G + off2, G, eps=0.0)
    assert np.abs(got2 - (G + off2)[unknown]).max() < 1e-8


def test_prior_completion_follows_prior_gradients_from_the_boundary(template, layout):
    n = len(layout.rows)
    prior = _prior(template, layout)
    # Seen: every part except the rear face and the trunk, with the prior's colours brightened by
    # a constant 20 (sRGB): the hidden parts must come out as prior + 20 (guidance = prior
    # gradients, boundary offset 20 everywhere); the transferred prior differs from the prior by
    # a gain, so compare inside the solve with the untransferred guide via poisson_fill.
    hidden = np.isin(layout.part, [PART_NAMES.index("rear_face"), PART_NAMES.index("trunk")])
    vals = np.clip(prior + 20, 0, 255)
    got = poisson_fill(layout, hidden, ~hidden, vals, prior, eps=1e-6)
    assert np.abs(got - vals[hidden]).max() < 0.05
    # And the full stage leaves nothing empty.
    s = _state(n)
    s.rgb[~hidden] = vals[~hidden]
    s.confidence[~hidden] = 0.5
    s.source[~hidden] = VISIBLE
    out = prior_completion(s, layout, prior)
    assert np.all(out.source[hidden] == PRIOR)
    assert np.all(out.confidence[hidden] == 0)
    assert np.abs(out.rgb[hidden] - vals[hidden]).mean() < 6.0


def test_complete_texture_has_no_holes_even_from_nothing(template, layout):
    s = _state(len(layout.rows))
    tex, stages = complete_state(s, template, keep_stages=True)
    inside = np.asarray(template.atlas_part) >= 0
    assert np.all(tex.source[inside] > 0)
    assert np.all(tex.source[~inside] == 0)
    assert len(stages) == 4
    # With nothing seen the result is the template prior.
    assert np.abs(tex.atlas[inside].astype(float) - np.asarray(template.prior_atlas)[inside]).max() <= 1


def test_fusion_picks_the_best_view(template, layout):
    n = len(layout.rows)
    a, b = _state(n), _state(n)
    a.rgb[:] = (200, 0, 0)
    a.confidence[:] = 0.9
    a.source[:] = VISIBLE
    b.rgb[:] = (0, 0, 200)
    b.confidence[:] = 0.2
    b.source[:] = VISIBLE
    half = layout.cols < layout.size // 2
    a.source[~half] = EMPTY
    a.confidence[~half] = 0
    f = fuse_visible([a, b], [1.0, 1.0], match_exposure=False)
    # Where both saw, the confident view wins (0.2/0.9)^4 = 0.2% weight for the other.
    assert np.all(f.rgb[half, 0] > 199) and np.all(f.rgb[half, 2] < 1)
    assert np.allclose(f.rgb[~half], (0, 0, 200))
    # Observation weights count too: a heavily down-weighted view loses.
    f2 = fuse_visible([a, b], [0.1, 1.0], match_exposure=False)
    assert np.all(f2.rgb[half, 2] > 150)
    # Through the VehicleTexture API (tracking's texture_fuser signature).
    ta, tb = state_to_texture(a, layout), state_to_texture(b, layout)
    fused = fuse_textures([ta, tb], np.array([1.0, 1.0]), template=template)
    st = texture_to_state(fused, layout)
    assert np.all(st.source > 0)
    assert np.all(st.rgb[half & (st.source == VISIBLE), 0] >= 199)


def test_psnr_and_ssim_hand_cases():
    a = np.zeros((16, 16), np.float64)
    b = a + 5.0
    assert psnr(a, b) == pytest.approx(10 * np.log10(255 ** 2 / 25.0))
    assert psnr(a, a) == float("inf")
    m = np.zeros((16, 16), bool)
    m[:4] = True
    c = b.copy()
    c[:4] = 0
    assert psnr(a, c, m) == float("inf")
    assert ssim(a, a) == pytest.approx(1.0)
    # Constant images: SSIM = (2 mu_x mu_y + C1) / (mu_x^2 + mu_y^2 + C1), variances 0.
    c1 = (0.01 * 255) ** 2
    x = np.full((20, 20), 100.0)
    y = np.full((20, 20), 120.0)
    assert ssim(x, y) == pytest.approx((2 * 100 * 120 + c1) / (100 ** 2 + 120 ** 2 + c1))
    rng = np.random.default_rng(0)
    n = rng.uniform(0, 255, (32, 32))
    assert ssim(n, -n + 255) < 0
    assert ssim(n, n + rng.normal(0, 5, n.shape)) > 0.9
