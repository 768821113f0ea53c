"""Thin launcher for a source checkout: ``python cli.py fit --loss=imitation ...``.

The real command line lives in :mod:`embodied_aux.cli`; this file is not installed.
"""
from embodied_aux.cli import main

if __name__ == "__main__":
    main()
