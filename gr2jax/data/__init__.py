"""The data stage: episode store, window sampling, host->device prefetch, video importers.

The on-disk format is documented in docs/data_format.md. `importers` needs PyAV (optional) and
is not imported here.
"""

from gr2jax.data.prefetch import Prefetcher
from gr2jax.data.store import (
    FORMAT_VERSION,
    Dataset,
    DatasetError,
    denormalize,
    normalize,
    open_dataset,
    stats_arrays,
)
from gr2jax.data.windows import WindowConfig, WindowSampler, dataset_episodes
from gr2jax.data.writer import DatasetWriter

__all__ = [
    "FORMAT_VERSION",
    "Dataset",
    "DatasetError",
    "DatasetWriter",
    "Prefetcher",
    "WindowConfig",
    "WindowSampler",
    "dataset_episodes",
    "denormalize",
    "normalize",
    "open_dataset",
    "stats_arrays",
]
