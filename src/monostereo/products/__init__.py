"""Products of a reconstruction as arrays: DEM gridding, orthoimages, hillshades.

Submodules: :mod:`~monostereo.products.dem` (``GridSpec``, ``grid_points``,
``dem_error_stats``), :mod:`~monostereo.products.ortho` (``orthoimage``),
:mod:`~monostereo.products.hillshade` (``hillshade``, ``hillshade_figure``). Their files are
written and read by :mod:`monostereo.io.products`.
Kept free of imports so that each submodule loads only what it needs.
"""
