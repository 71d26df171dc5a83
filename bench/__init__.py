"""The benchmark suite: `python -m bench SUITE [--robots ...] [--quick] [--out DIR]`."""
