"""A clone of the project must be all it needs: no test, script or module may reach outside
the repository root (a user's clone has no sibling folders, such as a shared fixtures one)."""
import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CODE_SUFFIXES = {".py", ".sh", ".cfg", ".ini", ".toml", ".txt", ".xml", ".yaml", ".yml", ""}


def tracked_code_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True)
    files = [REPO / name for name in out.stdout.decode().split("\0") if name]
    return [f for f in files if f.is_file() and f.suffix in CODE_SUFFIXES
            and "fixtures" not in f.parts and "maps" not in f.parts]


def depth(path: Path) -> int:
    """How many folders lie between the repository root and the file."""
    return len(path.relative_to(REPO).parts) - 1


def escapes(path: Path, text: str) -> list[str]:
    found = []
    for match in re.finditer(r"\.\./shared|/work/shared|(?<![\w.])/work/main", text):
        found.append(f"names {match.group(0)!r}")
    # Path(__file__).parents[k] is k folders above the file's own folder.
    for match in re.finditer(r"__file__\)?(?:\.resolve\(\))?\.parents\[(\d+)\]", text):
        if int(match.group(1)) > depth(path):
            found.append(f"climbs above the root with {match.group(0)!r}")
    for match in re.finditer(r"__file__\)?(?:\.resolve\(\))?((?:\.parent)+)", text):
        if match.group(1).count(".parent") - 1 > depth(path):
            found.append(f"climbs above the root with {match.group(0)!r}")
    # Shell: "$(dirname "$0")/../.." climbs one folder per "..".
    for match in re.finditer(r'dirname "?\$(?:0|\{BASH_SOURCE\[0\]\})"?\)"?((?:/\.\.)+)', text):
        if match.group(1).count("..") > depth(path):
            found.append(f"climbs above the root with {match.group(0)!r}")
    return found


def test_no_tracked_file_reads_outside_the_repository():
    # this file spells the forbidden patterns out to test the check itself
    problems = [f"{f.relative_to(REPO)}: {why}" for f in tracked_code_files()
                if f != Path(__file__).resolve()
                for why in escapes(f, f.read_text(errors="replace"))]
    assert problems == []


def test_the_escape_check_catches_what_it_is_for(tmp_path):
    # The check itself must be able to fail: a conftest that reads a sibling folder, and a script
    # one folder deep that climbs two folders.
    conftest = REPO / "test" / "conftest.py"
    assert escapes(conftest, 'FIXTURES = REPO.parent / "' + "../" + 'shared/fixtures"')
    assert escapes(conftest, "ROOT = Path(__file__).resolve().parents[2]")
    assert not escapes(conftest, "ROOT = Path(__file__).resolve().parents[1]")
    script = REPO / "scripts" / "test.sh"
    assert escapes(script, 'cd "$(dirname "$0")/../.."')
    assert not escapes(script, 'cd "$(dirname "$0")/.."')


def test_fixtures_are_in_the_checkout():
    for name in ("mapfgpt_tokenizer_golden.jsonl", "pogema_soft_steps.jsonl", "README.md"):
        assert (REPO / "test" / "fixtures" / name).is_file(), name
