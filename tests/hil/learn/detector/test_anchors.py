"""Anchor fitting: best possible recall by hand, k-means recovering clusters, refit only when needed."""

from __future__ import annotations

import numpy as np
import pytest

from hil.errors import ConfigError
from hil.learn.detector.anchors import fit_anchors, kmeans_anchors, metrics


def test_best_possible_recall_counts_labels_within_a_ratio_of_four_of_some_anchor():
    wh = np.array([[10.0, 10.0], [100.0, 30.0], [2.0, 2.0]])
    anchors = np.array([[10.0, 10.0], [40.0, 40.0]])
    # Label 1 matches anchor 1 exactly and anchor 2 at ratio 4 (not under 4: 0.25 is not > 1/4).
    # Label 2: w/h ratios to anchor 2 are 2.5 and 0.75 -> worst 1/2.5 = 0.4 > 0.25: matched.
    # Label 3: 2 px is 1/5 of anchor 1: unmatched.
    bpr, aat = metrics(wh, anchors)
    assert bpr == pytest.approx(2 / 3)
    assert aat == pytest.approx((1 + 1 + 0) / 3)


def test_kmeans_finds_three_size_clusters_sorted_by_area():
    rng = np.random.default_rng(0)
    centres = np.array([[8.0, 8.0], [40.0, 20.0], [120.0, 150.0]])
    wh = np.concatenate([c * rng.uniform(0.9, 1.1, (200, 2)) for c in centres])
    k = kmeans_anchors(wh, n=3, generations=50, seed=0)
    assert k == pytest.approx(centres, rel=0.15)
    assert list(np.argsort(k.prod(1))) == [0, 1, 2]


def test_the_reference_anchors_are_kept_when_they_cover_the_labels_and_refitted_for_tiny_objects():
    rng = np.random.default_rng(1)
    mid = rng.uniform(15, 200, (300, 2))
    kept = fit_anchors(mid)
    assert not kept.refitted
    assert kept.bpr >= 0.98
    tiny = rng.uniform(1.5, 3.0, (300, 2))
    refit = fit_anchors(tiny)
    assert refit.bpr_default < 0.98
    assert refit.refitted
    assert refit.bpr > refit.bpr_default
    assert len(refit.anchors_px) == 3
    assert all(len(row) == 6 for row in refit.anchors_px)


def test_too_few_labels_to_fit_nine_anchors_is_an_error_naming_the_count():
    with pytest.raises(ConfigError, match="got 4"):
        kmeans_anchors(np.ones((4, 2)) * 10)
