"""Benchmark the chamfer likelihood and the frame preprocessing -> bench/results/likelihood.json.

python bench/likelihood.py [--quick]
"""

import argparse
import json
from pathlib import Path

from gcmfa.experiments.likelihood_cost import run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="batches 100 and 1000 only")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "likelihood.json"))
    args = parser.parse_args()
    sizes = (100, 1000) if args.quick else (100, 500, 1000, 2500, 5000)
    result = run(batch_sizes=sizes)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
