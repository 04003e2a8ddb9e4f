"""The fuzz tests' tally: how many inputs each command was given, by input class and outcome (docs/reliability.md)."""

from .fuzzing import TRIED


def pytest_terminal_summary(terminalreporter):
    if not TRIED:
        return
    terminalreporter.section("inputs tried (command, input class: outcomes)")
    by_case: dict = {}
    for (command, kind, result), n in sorted(TRIED.items()):
        by_case.setdefault((command, kind), []).append(f"{result}: {n}")
    for command in sorted({c for c, _ in by_case}):
        total = sum(n for (c, _, _), n in TRIED.items() if c == command)
        terminalreporter.write_line(f"{command}: {total} inputs")
        for (c, kind), results in by_case.items():
            if c == command:
                terminalreporter.write_line(f"  {kind}: {', '.join(results)}")
