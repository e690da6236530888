"""Reports: the reconstruction report (HTML + PNG figures) and accuracy plots.

Kept free of imports so that each submodule loads only what it needs.
"""
