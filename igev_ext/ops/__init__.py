"""The public ops: validated wrappers over the dispatcher ops (or the reference fallback)."""

from .context_upsample import context_upsample
from .geometry import (CombinedGeoEncoding, GeoEncoding, StereoGeoEncoding, all_pairs_correlation, corr_lookup,
                       feature_corr_lookup, geo_volume_lookup, geometry_lookup)
from .gwc_volume import gwc_volume
from .patch_volume import multi_range_volumes, patch_volume

__all__ = ["CombinedGeoEncoding", "GeoEncoding", "StereoGeoEncoding", "all_pairs_correlation", "context_upsample",
           "corr_lookup", "feature_corr_lookup", "geo_volume_lookup", "geometry_lookup", "gwc_volume",
           "multi_range_volumes", "patch_volume"]
