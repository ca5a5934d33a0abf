"""``python -m carpool.benchmark``: the benchmark runner (:mod:`carpool.evaluation.benchmark`)
under its command-line name."""

from carpool.evaluation.benchmark import *  # noqa: F403 -- the runner's public names, under this path too
from carpool.evaluation.benchmark import main

if __name__ == "__main__":
    main()
