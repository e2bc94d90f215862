"""CI runs exactly the README's test command."""

from pathlib import Path

ROOT = Path(__file__).parent.parent


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    commands = [line for line in readme.splitlines()
                if line.startswith("python3 -m venv") and "pytest" in line]
    assert len(commands) == 1, "the README has one test command"
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert commands[0] in ci
    assert "demflow run configs/demo.yaml" in readme
