"""``python -m benchmarks``: the list of benchmarks; ``python -m benchmarks NAME run|report ...``: one of them."""

import sys

from benchmarks.harness import main

if __name__ == "__main__":
    sys.exit(main())
