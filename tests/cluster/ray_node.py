"""One Ray node as its own process (and process group), bound to the loopback interface.

    python tests/cluster/ray_node.py --head --port PORT --num-cpus 1 --temp-dir DIR --ready FILE
    python tests/cluster/ray_node.py --address 127.0.0.1:PORT --num-cpus 1 --temp-dir DIR --ready FILE

What `ray start` does (a `ray._private.node.Node`, as Ray's own `ray.cluster_utils.Cluster` builds
it), but in Ray's local-only mode: on Linux `ray start` resolves `--node-ip-address=127.0.0.1`
to the machine's outward address and binds its servers to every interface, and it refuses to
start a worker node in local-only mode. Here every node's IP is 127.0.0.1 and every Ray server
binds loopback. The test SIGKILLs this process's group to kill the node outright.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import time

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # read when ray is imported: loopback only
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--head", action="store_true")
    parser.add_argument("--port", type=int, default=0, help="GCS port (head)")
    parser.add_argument("--address", default=None, help="the head's GCS address (worker)")
    parser.add_argument("--num-cpus", type=int, default=1)
    parser.add_argument("--resources", default="{}", help="JSON custom resources")
    parser.add_argument("--temp-dir", required=True)
    parser.add_argument("--ready", required=True, help="file written (JSON) once the node is up")
    args = parser.parse_args()

    import ray._private.node
    from ray._private.parameter import RayParams

    params = RayParams(node_ip_address="127.0.0.1", num_cpus=args.num_cpus, num_gpus=0,
                       resources=json.loads(args.resources), temp_dir=args.temp_dir,
                       object_store_memory=100 * 1024 * 1024, include_dashboard=False,
                       min_worker_port=0, max_worker_port=0)
    if args.head:
        params.update(gcs_server_port=args.port)
    else:
        params.update(gcs_address=args.address, include_log_monitor=False, node_manager_port=0)
    node = ray._private.node.Node(params, head=args.head, shutdown_at_exit=False, spawn_reaper=False)

    def stop(*_):
        node.kill_all_processes(check_alive=False, allow_graceful=True, wait=True)
        os._exit(0)

    signal.signal(signal.SIGTERM, stop)
    with open(args.ready + ".part", "w") as handle:
        json.dump({"gcs_address": node.gcs_address, "node_id": node.node_id, "pid": os.getpid(),
                   "raylet_pid": node.all_processes["raylet"][0].process.pid}, handle)
    os.rename(args.ready + ".part", args.ready)
    while True:
        time.sleep(3600)


if __name__ == "__main__":
    main()
