"""Real traffic data: readers, regions, the data directory, day statistics and scenario sets.

Nothing here imports torch: the data layer is numpy only.
"""

from torchrl_atc.data.elsa import read_elsa_m1
from torchrl_atc.data.errors import DataFormatError, MissingDataError
from torchrl_atc.data.fetch import fetch, format_report
from torchrl_atc.data.flightplan import FlightPlans
from torchrl_atc.data.paths import data_dir
from torchrl_atc.data.regions import REGIONS, Box, region
from torchrl_atc.data.scenarios import SPLITS, ScenarioSet, entry_shifts, split_seeds
from torchrl_atc.data.so6 import read_so6
from torchrl_atc.data.sources import default_source, ensure_default_source, load_source
from torchrl_atc.data.stats import active_counts, day_info

__all__ = [
    "Box", "DataFormatError", "FlightPlans", "MissingDataError", "REGIONS", "SPLITS", "ScenarioSet",
    "active_counts", "data_dir", "day_info", "default_source", "entry_shifts", "fetch", "format_report",
    "ensure_default_source", "load_source", "read_elsa_m1", "read_so6", "region", "split_seeds",
]
