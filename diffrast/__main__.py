"""``python -m diffrast``: the same command line as the ``diffrast`` console script."""

import sys

try:
    from diffrast.cli import run
except KeyboardInterrupt:  # Ctrl-C while JAX is still being imported
    print("diffrast: error: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

if __name__ == "__main__":
    run()
