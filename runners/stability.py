"""``python -m runners.stability``: the loop's poles, margin and Remark 1, stability maps, the
identification of R and the check against trials (:mod:`admitsim.commands.stability`)."""

from admitsim.commands.stability import main

if __name__ == "__main__":
    raise SystemExit(main())
