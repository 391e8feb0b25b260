"""The documentation names every column the tool writes (docs/metrics.md)."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
from test_constrained import SMALL_SCENARIO

from mpcbench.output.report import write_results
from mpcbench.run import run_study
from mpcbench.studyfile import study_from_dict

DOCS = Path(__file__).resolve().parent.parent / "docs"


def _documented() -> set[str]:
    text = (DOCS / "metrics.md").read_text()
    names = set(re.findall(r"`([a-z0-9_<>]+)`", text))
    return {n.replace("<i>", "1").replace("<j>", "1") for n in names} | {
        n.replace("<i>", "2").replace("<j>", "2") for n in names
    }


def test_every_metrics_column_is_documented(tmp_path: Path) -> None:
    study = study_from_dict(
        {
            "name": "cols",
            "plant": "tape_transport",
            "controllers": [
                {"type": "relaxed", "N": 5, "alpha": 3.7, "reading": "bounded"},
                {"type": "alamir", "N": 5, "q": [10, 100], "r": [1, 1], "solvers": ["quadprog"]},
            ],
            "scenarios": [SMALL_SCENARIO],
        }
    )
    out = write_results(study, run_study(study, log=False), tmp_path / "cols")
    columns = set(pd.read_csv(out / "metrics.csv").columns)
    assert columns - _documented() == set()


ROOT = DOCS.parent


def test_readme_names_every_registered_backend_plant_and_kind() -> None:
    from mpcbench.kinds import KINDS
    from mpcbench.plants import BUNDLED
    from mpcbench.solvers import REGISTRY

    readme = (ROOT / "README.md").read_text()
    missing = [n for n in [*REGISTRY, *BUNDLED, *KINDS] if f"`{n}" not in readme]
    assert missing == []


def test_docs_links_resolve_and_nothing_points_outside_the_repository() -> None:
    texts = {p: p.read_text() for p in [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]}
    for path, text in texts.items():
        for target in re.findall(r"\]\(([^)#]+)\)", text):
            if not target.startswith("http"):
                assert (path.parent / target).exists(), (path.name, target)
        assert not re.search(r"DESIGN\.md|PAPER\.md|shared/|\bissue \d|#\d{1,3}\b", text), path
