"""Free-mode validity of a model on the first N joint-bar reference problems of each domain.

python3 bench/results/unaided_domains/free_ref.py MODEL N [REFERENCE]
"""

import sys
from pathlib import Path

from gideon_cd.lm.loading import load_model
from gideon_cd.lm.planning import plan
from gideon_cd.pddl.task import parse_task

SETS = (("no-macro", "domain_m_0.pddl"), ("macro", "domain_m_25_B.pddl"))


def main() -> None:
    model, n = load_model(sys.argv[1]), int(sys.argv[2])
    base = Path(sys.argv[3] if len(sys.argv) > 3 else "../shared/reference/joint-bar")
    for folder, domain in SETS:
        domain_text = (base / "domains" / domain).read_text()
        problems = sorted((base / folder / "problems").glob("*.pddl"))[:n]
        valid = 0
        for problem in problems:
            result = plan(parse_task(domain_text, problem.read_text()), None, model=model, mode="free", max_steps=100)
            valid += result.report.valid
        print(f"{folder}: free mode valid {valid} of {len(problems)}", flush=True)


if __name__ == "__main__":
    main()
