"""``monostereo version``: the package version and the versions of its key dependencies."""

from __future__ import annotations

import typer

from monostereo.cli.common import print_json


def register(app: typer.Typer) -> None:
    @app.command()
    def version(json_: bool = typer.Option(False, "--json", help="Print JSON.")) -> None:
        """Print the monostereo version and its key dependencies' versions."""
        import cv2
        import numpy
        import rasterio
        import scipy

        import monostereo

        info = {
            "monostereo": monostereo.__version__,
            "numpy": numpy.__version__,
            "scipy": scipy.__version__,
            "opencv": cv2.__version__,
            "rasterio": rasterio.__version__,
            "gdal": rasterio.__gdal_version__,
        }
        if json_:
            print_json(info)
        else:
            for k, v in info.items():
                typer.echo(f"{k:12s} {v}")
