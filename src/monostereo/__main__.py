"""``python -m monostereo``: the same as the ``monostereo`` command."""

from monostereo.cli.main import main

if __name__ == "__main__":
    main()
