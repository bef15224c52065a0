import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def quick_start_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.+?)\n```", section)


def test_ci_runs_exactly_the_readme_test_command():
    commands = quick_start_commands()
    assert len(commands) == 2, commands
    test_command = commands[1]
    assert "pytest" in test_command
    ci_lines = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line and not line.startswith("#")]
    assert test_command in ci_lines


def readme_calls(program: str) -> list[tuple[str, list[str]]]:
    """Every `PROGRAM NAME --option ...` the README shows, in code blocks or inline: (name, its options); PROGRAM
    is a regular expression (`v2r`, or `python benchmarks/` for the scripts)."""
    text = (ROOT / "README.md").read_text()
    snippets = [line for block in re.findall(r"```(?:bash|sh)?\n(.*?)```", text, re.S)
                for line in block.replace("\\\n", " ").splitlines()]
    snippets += [span.replace("\n", " ") for span in re.findall(r"`([^`]+)`", re.sub(r"```.*?```", "", text, flags=re.S))]
    calls = []
    for snippet in snippets:
        # a command's words run until a shell operator or a comment
        for m in re.finditer(rf"(?:^|[\s(]){program}([a-z_.]+)((?:\s+[^\s|;&>#]+)*)", snippet):
            calls.append((m.group(1), re.findall(r"(?<!\S)(--?[\w-]+)", m.group(2))))
    return calls


def test_every_command_and_option_the_readme_shows_exists():
    import typer

    from v2r.cli import app

    commands = typer.main.get_command(app).commands
    calls = readme_calls("v2r ")
    assert len(calls) > 50 and sum(len(options) for _, options in calls) > 100, "the README's commands were not found"
    wrong = []
    for name, options in calls:
        if name not in commands:
            wrong.append(f"v2r {name}")
            continue
        known = {o for p in commands[name].params for o in p.opts + p.secondary_opts} | {"--help"}
        wrong += [f"v2r {name} {o}" for o in options if o not in known]
    assert not wrong, f"the README shows what the CLI does not have: {sorted(set(wrong))}"


def test_every_benchmark_and_option_the_readme_shows_exists():
    calls = readme_calls(r"python benchmarks/")
    assert len(calls) > 10, "the README's benchmark commands were not found"
    wrong = []
    for script, options in calls:
        path = ROOT / "benchmarks" / script
        if not path.is_file():
            wrong.append(f"benchmarks/{script}")
            continue
        source = path.read_text()  # argparse names each option in a string: "--steps", or "state-frames" for f"--{name}"
        for sibling in re.findall(r"^(?:from|import) (\w+)", source, flags=re.M):  # options a sibling module adds
            if (ROOT / "benchmarks" / f"{sibling}.py").is_file():
                source += (ROOT / "benchmarks" / f"{sibling}.py").read_text()
        looped = re.findall(r'for \w+ in \(([^)]*)\):\s*\n\s*\w+\.add_argument\(f"--\{', source)
        known = set(re.findall(r'"(--[\w-]+)"', source)) | {f"--{n}" for names in looped for n in re.findall(r'"([\w-]+)"', names)}
        wrong += [f"benchmarks/{script} {o}" for o in options if o not in known | {"--help"}]
    assert not wrong, f"the README shows what the benchmarks do not have: {sorted(set(wrong))}"


def test_table_one_is_the_shipped_reports():
    """The README's Table I, cell by cell, is what the shipped eval reports hold (a rerun must update both)."""
    import json

    text = (ROOT / "README.md").read_text()
    section = text.split("**Task success (Table I layout)**", 1)[1]
    rows = [line for line in section.split("\n\n", 2)[1].splitlines() if line.startswith("|")]
    header = [c.strip() for c in rows[0].strip("|").split("|")]
    reports = {"Vid2Robot": "vid2robot-tiny_eval_paper9.json", "BC-Z": "bcz-tiny_eval_paper9.json"}
    shown = 0
    for line in rows[2:]:
        cells = dict(zip(header, (c.strip().strip("*") for c in line.strip("|").split("|"))))
        report = json.loads((ROOT / "examples" / "results" / reports[cells["model"]]).read_text())
        (row,) = [r for r in report["tables"]["success"] if r["prompts"] == cells["prompts"]]
        for verb in header[2:-2]:
            assert cells[verb] == f"{100 * row[verb]:.0f}%", (cells["model"], cells["prompts"], verb)
        assert cells["overall"] == f"{100 * row['overall']:.1f}%" and int(cells["rollouts"]) == row["trials"]
        shown += 1
    assert shown == 4


def test_the_readme_states_the_suite_size(request):
    """The Layout's test count is the suite's. Only a run of the whole suite (the README's command, or pytest with
    no path, -k, -m, --lf, --sw, --deselect or --ignore) knows it; any other run skips this."""
    config = request.config
    option = config.option
    narrowed = (option.keyword, option.markexpr, option.lf, option.stepwise, option.deselect, option.ignore,
                option.ignore_glob)
    whole = config.args_source == pytest.Config.ArgsSource.TESTPATHS and not any(narrowed)
    if not whole:
        pytest.skip("only a run of the whole suite counts it")
    stated = re.search(r"`python -m pytest` \((\d+) tests", (ROOT / "README.md").read_text())
    assert stated, "the README's Layout no longer says how many tests there are"
    assert int(stated.group(1)) == len(request.session.items)
