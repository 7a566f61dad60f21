"""``python -m retain`` is the ``retain`` command."""

from retain.cli import main

if __name__ == "__main__":
    main()
