"""Products of a reconstruction: DEM gridding and writing, orthoimages, hillshades.

Submodules: :mod:`~monostereo.products.dem` (``GridSpec``, ``grid_points``, ``write_dem``,
``dem_error_stats``), :mod:`~monostereo.products.ortho` (``orthoimage``),
:mod:`~monostereo.products.hillshade` (``hillshade``, ``write_hillshade_png``).
Kept free of imports so that each submodule loads only what it needs.
"""
