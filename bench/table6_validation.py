"""Table 6 model capacity per action, chosen on validation clips (not the Table 6 clips).

Usage: python bench/table6_validation.py [--out DIR] [--actions a,b] [--frames T] [--trials R]
Writes DIR/validation.json (default bench/results/table6_validation) and prints the table.
"""

import argparse

from gcmfa.errors import InputError
from gcmfa.experiments.table6_validation import format_validation, run_validation


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="bench/results/table6_validation")
    p.add_argument("--actions", default=None, help="comma list (default: all)")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--trials", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    actions = a.actions.split(",") if a.actions else None
    try:
        result = run_validation(a.out, actions, frames=a.frames, trials=a.trials, seed=a.seed)
    except InputError as err:  # one line and exit 2, as the CLI does
        p.error(str(err))
    print(format_validation(result))


if __name__ == "__main__":
    main()
