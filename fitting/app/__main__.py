"""`python -m fitting.app`: the `diffrast` command (render, fit, demo)."""

import sys

try:
    from fitting.app.cli import run
except KeyboardInterrupt:  # Ctrl-C while JAX is still being imported
    print("diffrast: error: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

if __name__ == "__main__":
    run()
