"""The docs a user of the package gets: self-contained, and their tables agree with the YAML and the policies."""

import math
import re
from pathlib import Path

import gymnasium as gym
import pytest
import yaml

from sb3_es.policies import LinearPolicy

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = [ROOT / "README.md", ROOT / "pyproject.toml", *ROOT.glob("docs/**/*.md"), *ROOT.glob("hyperparams/**/*.yml"),
           *ROOT.glob("sb3_es/**/*.py"), *ROOT.glob("benchmarks/*.py"), *ROOT.glob("startup/*")]  # fmt: skip
#: files a user of the package does not have (the project's working notes)
UNAVAILABLE = re.compile("|".join([r"\.\./shared", r"shared/seeds", "DESIGN" + r"\.md", r"seeds/000_"]))
CITATION = (
    'Wong, de Nobel, Bäck, Plaat, Kononova, *"Solving Deep Reinforcement Learning Tasks with\n'
    'Evolution Strategies and Linear Policy Networks"*, arXiv:2402.06912 (2024)'
)


def test_no_reference_to_files_users_do_not_have():
    hits = []
    for path in SHIPPED:
        lines = path.read_text(encoding="utf-8").splitlines() if path.is_file() else []
        hits += [f"{path.relative_to(ROOT)}:{i}" for i, line in enumerate(lines, 1) if UNAVAILABLE.search(line)]
    assert not hits, hits


def test_readme_cites_the_paper():
    assert CITATION in (ROOT / "README.md").read_text(encoding="utf-8")


def _zoo_table():
    text = (ROOT / "docs" / "zoo.md").read_text(encoding="utf-8")
    section = text.split("## Population size and weights per env", 1)[1].split("\n## ", 1)[0]
    rows = [line.strip("|").split("|") for line in section.splitlines() if line.startswith("| ") and "---" not in line]
    return {cells[0].strip(): [c.strip() for c in cells[1:]] for cells in rows[1:]}


def test_population_table_matches_the_yaml_and_the_policy():
    """docs/zoo.md: n = inputs x outputs = LinearPolicy.n_params, formula values, and 'used' = the YAML's lambda."""
    pytest.importorskip("mujoco")
    pytest.importorskip("Box2D")
    table = _zoo_table()
    config = yaml.safe_load((ROOT / "hyperparams" / "csa_es.yml").read_text(encoding="utf-8"))
    assert len(table) == 12
    for env_id, (inputs, outputs, n, rule, value, used) in table.items():
        if env_id.startswith("ALE/"):
            assert (inputs, n, used) == ("128", "512-2304", str(config["atari"]["population_size"]))
            continue
        env = gym.make(env_id)
        policy = LinearPolicy(env.observation_space, env.action_space)
        env.close()
        assert (int(inputs) * int(outputs), int(n)) == (policy.n_params, policy.n_params), env_id
        assert int(used) == config[env_id]["population_size"], env_id
        n = policy.n_params
        formulas = {"lambda_def": min(128, max(32, n // 2)), "lambda_cma": 4 + math.floor(3 * math.log(n))}
        if rule in formulas:
            assert int(value) == formulas[rule], env_id
        else:
            assert int(rule) == int(used) and value == "", env_id
