"""The project speaks of itself only: no tracked file names a working session, an issue number
or a design document outside the repository; a figure's age is a date or a commit id."""
import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# test/fixtures may describe recorded data in the words of its source
EXEMPT = ("test/fixtures/",)
WORDS = re.compile(r"(?<![A-Za-z])sessions?[\s_-]*\d+|\bissues?\s*#?\d+|DESIGN\.md", re.IGNORECASE)


def tracked_text_files():
    out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True)
    for name in out.stdout.decode().split("\0"):
        path = REPO / name
        if not name or name.startswith(EXEMPT) or not path.is_file() or path == Path(__file__):
            continue
        data = path.read_bytes()
        if b"\0" not in data[:4096]:  # text, not a checkpoint or a picture
            yield name, data.decode("utf-8", errors="replace")


def test_no_tracked_file_speaks_of_sessions_issues_or_outside_designs():
    found = [f"{name}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)!r}"
             for name, text in tracked_text_files() for m in WORDS.finditer(text)]
    names = [name for name, _ in tracked_text_files() if WORDS.search(Path(name).name)]
    assert not found and not names, found[:20] + names


def test_the_pattern_finds_what_it_forbids():
    # the forbidden words assembled here, so that this file does not itself contain them
    s, i, d = "sess" + "ion", "iss" + "ue", "DES" + "IGN"
    for text in (f"{s} 8", f"{s.title()}-12", f"results_{s}9.log", f"{i} #17", f"{i} 18",
                 f"docs/{d}.md"):
        assert WORDS.search(text), text
    assert not WORDS.search("RaySession(2)") and not WORDS.search('scope="session"')
