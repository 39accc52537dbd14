"""``[local] executor = "ray"``: star inference as Ray tasks across a Ray cluster's machines.

The adapter is built once per Ray actor (weights loaded once per GPU): ``workers`` actors, each
holding ``gpus_per_star`` GPUs (1 by default, 0 for CPU-only stand-in tests). gluemap's worker
threads call :meth:`RayExecutor.reconstruct_star` concurrently (``ray.get`` releases the GIL);
each call takes a free actor, runs the star on it, and hands the members back to gluemap, which
writes them into the same per-star cache as a local run: a run can resume on either executor.
The global stages stay in the gluemap process.

The actors import this package from the driver's copy (``runtime_env`` ``py_modules``), so the
cluster's machines need the upstream packages and weights, not gluemap. An adapter that cannot
be built on the cluster (package, weights or CUDA missing there) fails the actors' start, which
is reported when gluemap creates the backend (validation, exit 2).
"""

import os
import queue
import threading

from .runtime import BackendUnavailable

# Executors alive in this process, and whether this process started the local Ray instance:
# the last one closed shuts that instance down (the bridge closes its adapter when gluemap
# destroys the backend), so no Ray process outlives gluemap.
_LOCK = threading.Lock()
_OPEN = 0
_STARTED_HERE = False


class RayExecutor:
    def __init__(self, adapter, options, executor):
        try:
            import ray
        except ImportError as e:
            raise BackendUnavailable(f"[local] executor = \"ray\": cannot import ray ({e}); pip install ray") from e
        self.ray = ray
        address = executor.get("address") or None
        gpus = float(executor.get("gpus_per_star", 1.0))
        package = os.path.dirname(os.path.abspath(__file__))
        global _OPEN, _STARTED_HERE
        with _LOCK:
            if not ray.is_initialized():
                ray.init(address=address, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True,
                         runtime_env={"py_modules": [package]})
                _STARTED_HERE = True
            _OPEN += 1
        self.closed = False
        workers = int(executor.get("workers", 0))
        if workers <= 0:
            resources = ray.cluster_resources()
            workers = int(resources.get("GPU", 0) // gpus) if gpus > 0 else int(resources.get("CPU", 1))
        if workers <= 0:
            raise BackendUnavailable(f"[local] executor = \"ray\": the cluster at {address or 'this machine'} has no GPU for "
                                     f"ray_gpus_per_star = {gpus} (cluster resources: {ray.cluster_resources()})")

        @ray.remote
        class StarActor:
            def __init__(self, name, opts):
                from gluemap_adapters import create_local_reconstructor

                self.adapter = create_local_reconstructor(name, opts)

            def ready(self):
                return os.getpid()

            def reconstruct_star(self, images):
                return self.adapter.reconstruct_star(images)

        self.actors = [StarActor.options(num_gpus=gpus, num_cpus=1).remote(adapter, options) for _ in range(workers)]
        try:
            ray.get([a.ready.remote() for a in self.actors])
        except Exception as e:  # noqa: BLE001 - the actor's constructor error, wrapped by Ray
            self.close()
            raise BackendUnavailable(f"adapter {adapter!r} cannot start on the Ray cluster: {e}") from e
        self.free = queue.Queue()
        for a in self.actors:
            self.free.put(a)
        self.adapter = adapter

    def reconstruct_star(self, images):
        actor = self.free.get()
        try:
            return self.ray.get(actor.reconstruct_star.remote(images))
        except self.ray.exceptions.RayTaskError as e:
            # The adapter's own exception and its remote traceback.
            raise RuntimeError(f"on the Ray cluster: {e}") from None
        finally:
            self.free.put(actor)

    def close(self):
        """Kill the actors; the last executor of this process shuts down a Ray instance it started."""
        global _OPEN, _STARTED_HERE
        if self.closed:
            return
        self.closed = True
        for a in getattr(self, "actors", []):
            self.ray.kill(a)
        with _LOCK:
            _OPEN -= 1
            if _OPEN == 0 and _STARTED_HERE:
                self.ray.shutdown()
                _STARTED_HERE = False
