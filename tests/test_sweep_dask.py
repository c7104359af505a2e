"""The same sweep on a real Dask LocalCluster (2 worker processes) as locally, bit for bit."""

from __future__ import annotations

from dask.distributed import Client, LocalCluster
from mpctune import scenarios
from mpctune.sweep import engine
from mpctune.sweep.grid import Grid, Setting


def test_local_cluster_gives_the_local_table_bit_for_bit(tmp_path):
    g = Grid(
        scenarios.suite(["paper", "noise-drift"], duration=1.0),
        [
            Setting.fixed(0.03),
            Setting.fixed(1.0),
            Setting("precision", tuning={"law": "precision"}),
        ],
        [0, 1],
    )
    local = engine.run_sweep(g, tmp_path / "local", workers=0)
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        remote = engine.run_sweep(g, tmp_path / "dask", executor=client.get_executor(), chunk=1)
        pids = {t["pid"] for t in remote.timings}
    assert remote.ran_cells == g.n_cells == 12
    assert len(pids) == 2  # both worker processes took tasks
    assert (tmp_path / "dask" / "rows.csv").read_bytes() == (
        tmp_path / "local" / "rows.csv"
    ).read_bytes()
    # the same values (NaN-free columns compared as text, so that NaN equals NaN)
    assert [repr(r) for r in remote.rows] == [repr(r) for r in local.rows]
