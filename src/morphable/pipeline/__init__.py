"""Running the per-scan stages of a build: in this process or on Dask (:mod:`.executor`)."""

from morphable.pipeline.executor import Outcome, iter_items, map_items

__all__ = ["Outcome", "iter_items", "map_items"]
