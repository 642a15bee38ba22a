"""Running the per-scan stages of a build: in this process or on Dask (:mod:`.executor`)."""

from morphable.pipeline.executor import Outcome, map_items

__all__ = ["Outcome", "map_items"]
