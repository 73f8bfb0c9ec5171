"""``python -m diffrast``: the same command line as the ``diffrast`` console script."""

from diffrast.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
