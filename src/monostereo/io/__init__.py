"""File formats: job files, observations, rasters (GDAL via rasterio), point clouds, atomic writes.

Kept free of imports so that each submodule loads only what it needs.
"""
