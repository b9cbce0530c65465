"""``./rattle map`` in tiles over a Dask cluster (``--workers`` / ``--scheduler``) and stacks of maps
over a further parameter (``--stack``): the same numbers as the map computed at once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gear_rattle_analysis import cli
from gear_rattle_analysis.map_tiles import tile_slices

SEED_RIG = str(Path(__file__).resolve().parents[2] / "rigs" / "seed_rig.yaml")
GRID = ["--eps", "0.39:0.46:9", "--phase", "0:6.2832:11", "--periods", "40", "--quiet"]


def test_tiles_cover_the_grid_once():
    for n_eps, n_phase, tile in ((9, 11, 4), (256, 256, 32), (3, 5, 100), (1, 1, 1)):
        hits = np.zeros((n_eps, n_phase), int)
        for se, sp in tile_slices(n_eps, n_phase, tile):
            assert se.stop - se.start <= tile and sp.stop - sp.start <= tile
            hits[se, sp] += 1
        assert (hits == 1).all()


@pytest.mark.slow
def test_a_map_in_tiles_and_a_stack_equal_the_maps_computed_at_once(tmp_path, capsys):
    assert cli.main(["map", "--rig", SEED_RIG, *GRID, "--out", str(tmp_path / "plain")]) == 0
    assert cli.main(["map", "--rig", SEED_RIG, *GRID, "--out", str(tmp_path / "tiled"), "--workers", "2",
                     "--tile", "4"]) == 0
    assert cli.main(["map", "--rig", SEED_RIG, *GRID, "--out", str(tmp_path / "stack"), "--workers", "2",
                     "--stack", "damping=0.005:0.007:3"]) == 0
    assert "embedded LocalCluster" in capsys.readouterr().err
    for method in ("closed_form", "simulation"):
        stem = f"map_{method}_psi3.142"
        plain = np.load(tmp_path / "plain" / f"{stem}.npz")
        tiled = np.load(tmp_path / "tiled" / f"{stem}.npz")
        for key in ("amplitude_rad", "h_over_h_crit", "eps_rad", "phase_rel_rad"):
            assert np.array_equal(plain[key], tiled[key], equal_nan=True), (method, key)
        assert (tmp_path / "tiled" / f"{stem}.csv").read_text() == (tmp_path / "plain" / f"{stem}.csv").read_text()
        stack = np.load(tmp_path / "stack" / f"{stem}_stack_damping.npz")
        assert stack["amplitude_rad"].shape == (3, 9, 11) and np.allclose(stack["values"], [0.005, 0.006, 0.007])
        assert np.array_equal(stack["amplitude_rad"][2], plain["amplitude_rad"], equal_nan=True)  # the rig's 0.007
        lighter = np.load(tmp_path / "stack" / f"{stem}_damping0.005.npz")
        assert np.array_equal(lighter["amplitude_rad"], stack["amplitude_rad"][0], equal_nan=True)
        assert not np.array_equal(stack["amplitude_rad"][0], stack["amplitude_rad"][2], equal_nan=True)


@pytest.mark.parametrize("extra,named", [(["--stack", "friction=0:1:3"], "option --stack"),
                                         (["--stack", "damping=0.005:20:3"], "option --stack"),
                                         (["--workers", "2", "--tile", "0"], "option --tile"),
                                         (["--workers", "0"], "option --workers")])
def test_bad_map_cluster_options_are_one_line(extra, named, tmp_path, capsys):
    out = tmp_path / "o"
    assert cli.main(["map", "--rig", SEED_RIG, *GRID, "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err, err
    assert not out.exists()
