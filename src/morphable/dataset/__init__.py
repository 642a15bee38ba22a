"""Find the scans in a folder: BU-4DFE, BU-3DFE or manifest layouts."""

from morphable.dataset.discovery import (
    EMOTIONS,
    Dataset,
    Scan,
    find_scans,
)
from morphable.dataset.summary import ScanSummary, summarise

__all__ = ["EMOTIONS", "Dataset", "Scan", "ScanSummary", "find_scans", "summarise"]
