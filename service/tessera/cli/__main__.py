"""``python -m tessera.cli``: the ``tessera`` command line."""

from . import main

if __name__ == "__main__":
    raise SystemExit(main())
