"""``python -m retain.cli`` is the ``retain`` command, as ``python -m retain`` is."""

from retain.cli import main

if __name__ == "__main__":
    main()
