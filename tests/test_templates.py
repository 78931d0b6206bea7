"""Template sampling: a seed draws from a Gaussian fitted to the learned templates."""

import numpy as np
import pytest

from gesturegen import templates as T

SCALE = np.array([3.0, 1.0, 0.5, 0.2])
CENTRE = np.array([5.0, -3.0, 0.0, 1.0])


def learned(n, seed=0):
    return (np.random.default_rng(seed).normal(size=(n, 4)) * SCALE + CENTRE).astype(np.float32)


def test_seeded_templates_have_the_learned_templates_mean_and_scale():
    rows = learned(2000)  # many rows: the shrinkage is negligible
    draws = np.stack([T.sample(s, 4, rows) for s in range(1500)])
    assert draws.dtype == np.float32 and draws.shape == (1500, 4)
    assert np.allclose(draws.mean(0), rows.mean(0), atol=0.1 * SCALE.max())
    assert np.allclose(draws.std(0), rows.std(0), rtol=0.1)
    assert np.array_equal(T.sample(7, 4, rows), T.sample(7, 4, rows))  # a seed is reproducible
    assert not np.allclose(T.sample(7, 4, rows), T.sample(8, 4, rows))


def test_few_templates_are_shrunk_to_a_full_rank_gaussian_of_the_same_total_spread():
    rows = np.random.default_rng(1).normal(size=(12, 32)) * np.linspace(0.2, 2, 32) + 1.0
    mean, root = T.fit_gaussian(rows, 32)
    cov = root @ root
    xc = rows - rows.mean(0)
    assert np.allclose(mean, rows.mean(0))
    assert np.trace(cov) == pytest.approx(np.trace(xc.T @ xc / 12))  # shrinkage keeps tr S
    assert np.linalg.eigvalsh(cov).min() > 0.05 * np.trace(cov) / 32  # 12 rows, yet full rank
    sklearn = pytest.importorskip("sklearn.covariance")
    assert np.allclose(cov, sklearn.ledoit_wolf(rows)[0], atol=1e-8)


def test_without_templates_a_seed_is_a_standard_normal_draw():
    z = np.random.default_rng(3).standard_normal(4).astype(np.float32)
    for table in (None, np.zeros((0, 4)), learned(1), np.ones((5, 4))):  # none, 1 row, no spread
        assert np.array_equal(T.sample(3, 4, table), z)
    assert T.fit_gaussian(None) is None


def test_bad_seed_or_template_table_is_refused():
    with pytest.raises(T.TemplateError, match="non-negative"):
        T.sample(-1, 4, learned(10))
    with pytest.raises(T.TemplateError, match="shape"):
        T.sample(0, 8, learned(10))


def test_learned_sampling_draws_the_learned_templates_themselves():
    rows = learned(5)
    draws = np.stack([T.draw(s, "learned", 4, rows) for s in range(400)])
    hits = [(draws == r).all(axis=1).sum() for r in rows]
    assert sum(hits) == 400 and min(hits) > 40  # every draw a row; each row drawn (uniform: 80)
    assert np.array_equal(T.draw(9, "learned", 4, rows), T.draw(9, "learned", 4, rows))
    assert np.array_equal(T.draw(2, "fitted", 4, rows), T.sample(2, 4, rows))
    assert np.array_equal(T.draw(2, "normal", 4, rows), T.sample(2, 4, None))
    with pytest.raises(T.TemplateError, match="no learned templates"):
        T.draw(0, "learned", 4, None)
    with pytest.raises(T.TemplateError, match="non-negative"):
        T.draw(-1, "learned", 4, rows)
