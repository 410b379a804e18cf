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


USER_INSTALL = 'python -m pip install torch==2.13.0 && python -m pip install ".[zoo,mujoco]"'
DEVELOPER_INSTALL = 'python -m pip install torch==2.13.0 && python -m pip install -e ".[test,zoo,mujoco,box2d,atari,ray]"'
TEST_COMMAND = 'python -m pytest -q -m "not slow"'
MAIN_COMMAND = "python -m rl_zoo3.train --algo csa_es --env CartPole-v1"


def test_readme_installs_for_use_first_then_trains_then_tests():
    """The first command is a user install; "Train" (learn() and the zoo command) comes before the developer install
    and the test command, which are still there for a fresh machine (and the test command is the one CI runs)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    commands = re.findall(r"```bash\n(.*?)```", text, re.DOTALL)
    assert commands[0].splitlines()[0] == USER_INSTALL
    train = text.index("\n## Train\n")
    assert text.index(USER_INSTALL) < train < text.index("model.learn(") < text.index(MAIN_COMMAND)
    assert text.index(MAIN_COMMAND) < text.index(DEVELOPER_INSTALL) < text.index(TEST_COMMAND)
    assert TEST_COMMAND in (ROOT / ".ci" / "run").read_text(encoding="utf-8")


def test_readme_is_short_and_its_detail_is_in_the_docs():
    """At most 75 hand-written lines (half of the 187 the README once had, less the generated headline table, which
    grows with the runs); the install details, the zoo's commands and the results' reading have their docs pages."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start, end = text.index("<!-- headline:start -->"), text.index("<!-- headline:end -->")
    assert len((text[:start] + text[end:]).splitlines()) <= 75
    assert "](docs/install.md" in text and "](docs/zoo.md" in text and "](docs/leaderboard.md#the-headline-table" in text
    assert DEVELOPER_INSTALL in (ROOT / "docs" / "install.md").read_text(encoding="utf-8")
    assert "sb3_es_startup" in (ROOT / "docs" / "zoo.md").read_text(encoding="utf-8")  # how the registration works
    assert "\n## The headline table\n" in (ROOT / "docs" / "leaderboard.md").read_text(encoding="utf-8")


ALGORITHM_SECTIONS = ["## Notes", "## Can I use?", "## Example", "## Results", "### How to replicate the results",
                      "## Parameters"]  # fmt: skip


@pytest.mark.parametrize("algo", ["csa_es", "sep_cma_es", "cma_es"])
def test_algorithm_pages_follow_the_sb3_contrib_layout(algo):
    """Notes, Can I use?, Example, Results (with the generated block of `report --update-docs`), How to replicate,
    Parameters, in this order, each once."""
    text = (ROOT / "docs" / f"{algo}.md").read_text(encoding="utf-8")
    headings = [line for line in text.splitlines() if line.startswith("## ") or line.startswith("### How to")]
    assert [h for h in headings if h in ALGORITHM_SECTIONS] == ALGORITHM_SECTIONS
    results = text.split("\n## Results\n", 1)[1].split("\n## ", 1)[0]
    assert results.count("<!-- results:start -->") == 1 and results.count("<!-- results:end -->") == 1
    assert "python -m rl_zoo3.train --algo " + algo in text.split("\n## Example\n", 1)[1].split("\n## ", 1)[0]


def test_restarts_have_their_own_page():
    restarts = (ROOT / "docs" / "restarts.md").read_text(encoding="utf-8")
    assert "| criterion | option (default) | source |" in restarts and "restart_kwargs=dict(target_return=500)" in restarts
    index = (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    assert "| criterion |" not in index and "](restarts.md)" in index
    assert '"restarts"' in (ROOT / "docs" / "conf.py").read_text(encoding="utf-8")  # in the site's navigation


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
