"""growlib.cluster: the one LocalCluster of the study."""

from __future__ import annotations

import socket
import warnings

from growlib.cluster import dask_client, local_cluster


def test_a_local_cluster_does_not_contend_for_the_dashboard_port():
    """With 8787 taken (by another cluster on this machine, say a campaign's), a second starts without distributed's
    'Port 8787 is already in use' warning: its scheduler's HTTP server takes a free port (before, it tried 8787)."""
    holder = socket.socket()
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        holder.bind(("", 8787))
        holder.listen()
    except OSError:  # already taken, which is the case under test either way
        pass
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with local_cluster(1, processes=False) as cluster:
                assert cluster.scheduler.http_server.port not in (8787, 0)
    finally:
        holder.close()
    assert not [w for w in caught if "already in use" in str(w.message)]


def test_dask_client_closes_the_cluster_it_opened():
    with dask_client(1) as client:
        assert client.submit(sum, [1, 2]).result() == 3
    assert client.status == "closed"
