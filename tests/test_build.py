"""build-site: products, caching by content, and a stale build refused."""

import json
import shutil

import numpy as np
import pytest
from helpers import TINY_SITE, run_cli

from sweeploc_cli.errors import InputError
from sweeploc_cli.models.site import load_site
from sweeploc_cli.sitebuild.tables import build_site, load_site_build


@pytest.fixture
def site_copy(tmp_path):
    folder = tmp_path / "tiny"
    shutil.copytree(TINY_SITE, folder, ignore=shutil.ignore_patterns("build"))
    return folder


def test_build_products_are_consistent(site_copy):
    site = load_site(site_copy)
    folder, reused = build_site(site, sweeps=500)
    assert not reused and (folder / "build.json").is_file()
    build = load_site_build(site)
    k = len(site.landmarks)
    assert build.transition_counts_cw.shape == (k, k)
    assert build.transition_counts_cw.sum() > 0
    assert np.all(np.diag(build.transition_counts_cw) == 0)
    assert np.array_equal(build.covisible, build.covisible.T)
    assert site.geometry.is_accessible(build.grid_xy).all()
    # each cell's likelihoods are the per-point ones in 1/255, rounded up
    cells = build.grid_xy[::37]
    exact = site.geometry.detection_likelihood(cells)
    stored = build.grid_likelihood[::37].astype(float) / 255
    assert np.all(stored >= exact - 1e-6) and np.all(stored < exact + 1 / 255 + 1e-6)
    assert np.array_equal(build.grid_visible[::37], exact > 0)
    # and every board a person would call in view (30 m, 75 degrees, unoccluded) counts
    for c in range(0, len(build.grid_xy), 37):
        in_view = site.geometry.visible_landmarks(build.grid_xy[c])
        assert build.grid_visible[c, in_view].all()
    a = build.transitions("cw", smoothing=0.1)
    assert np.allclose(a.sum(axis=1), 1.0)


def test_second_build_is_reused_and_an_edit_invalidates_it(site_copy):
    site = load_site(site_copy)
    build_site(site, sweeps=300)
    assert build_site(site, sweeps=300)[1] is True
    assert build_site(site, sweeps=400)[1] is False  # other parameters: rebuilt
    raw = json.loads((site_copy / "site.json").read_text())
    raw["description"] = "edited"
    (site_copy / "site.json").write_text(json.dumps(raw))
    with pytest.raises(InputError, match="changed since it was built"):
        load_site_build(load_site(site_copy))


def test_build_site_command(site_copy):
    result = run_cli("build-site", site_copy, "--sweeps", 300, "--detector", "none", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["reused"] is False and summary["sweeps"] == 300
    again = run_cli("build-site", site_copy, "--sweeps", 300, "--detector", "none", "--json")
    assert json.loads(again.stdout)["reused"] is True
    bad = run_cli("build-site", site_copy / "missing")
    assert bad.returncode != 0 and "Traceback" not in bad.stderr


def test_covisibility_in_blocks_is_the_integer_product():
    from sweeploc_cli.sitebuild.tables import covisibility

    visible = np.random.default_rng(3).random((5_000, 40)) < 0.03
    expected = (visible.T.astype(np.int64) @ visible.astype(np.int64)) > 0
    assert np.array_equal(covisibility(visible, rows_per_block=1_234), expected)
    assert np.array_equal(covisibility(visible), expected)
