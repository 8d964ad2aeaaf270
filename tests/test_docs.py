"""The documents as a user meets them: a README short enough to read, every Markdown file reachable
from it or from the docs index, every relative link pointing at a file that exists, and no
committed file holding one machine's absolute paths (a record that cannot be pasted elsewhere)."""
import os
import re
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SKIPPED = (".venv", "runs", ".pytest_cache", "build", ".git", "td3fg_jax.egg-info")
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def repository_files() -> list[str]:
    """The tracked files (git ls-files in a clone), else every file outside the ignored folders."""
    try:
        listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
        return [path for path in listed.splitlines() if os.path.isfile(os.path.join(ROOT, path))]
    except (OSError, subprocess.CalledProcessError):
        found = []
        for folder, dirs, files in os.walk(ROOT):
            dirs[:] = [d for d in dirs if d not in SKIPPED]
            found += [os.path.relpath(os.path.join(folder, name), ROOT) for name in files]
        return found


def links_of(path: str) -> set[str]:
    """The repository paths a Markdown file links to (relative links only)."""
    with open(os.path.join(ROOT, path)) as f:
        text = f.read()
    folder = os.path.dirname(path)
    return {os.path.normpath(os.path.join(folder, target)) for target in LINK.findall(text)
            if not target.startswith(("http://", "https://", "mailto:"))}


def test_the_readme_is_a_users_document_of_at_most_200_lines():
    with open(os.path.join(ROOT, "README.md")) as f:
        assert len(f.read().splitlines()) <= 200


def test_every_markdown_file_is_linked_from_the_readme_or_the_docs_index():
    documents = {path for path in repository_files() if path.endswith(".md")}
    linked = links_of("README.md") | links_of(os.path.join("docs", "README.md")) | {"README.md"}
    assert not documents - linked, f"linked from neither README.md nor docs/README.md: {sorted(documents - linked)}"


def test_every_relative_link_in_the_documents_points_at_a_file_that_exists():
    for path in (p for p in repository_files() if p == "README.md" or p.startswith("docs" + os.sep)):
        for target in links_of(path):
            assert os.path.exists(os.path.join(ROOT, target)), f"{path} links to {target}, which does not exist"


# One machine's folders: a checkout's own path, or a home or work folder named in full. Scratch paths
# a command suggests (/tmp/...) are the same on every machine and are not matched.
MACHINE_PATH = re.compile(r"(?<![\w.~$])/(?:home|Users|work|root|mnt)/[\w.-]+/")


def test_no_committed_file_holds_a_machines_absolute_path():
    offenders = []
    for path in repository_files():
        try:
            with open(os.path.join(ROOT, path), encoding="utf-8") as f:
                text = f.read()
        except (UnicodeDecodeError, OSError):
            continue  # binary files (demos, images)
        if ROOT in text or MACHINE_PATH.search(text):
            offenders.append(path)
    assert not offenders, f"files holding an absolute path of a machine: {offenders[:10]}"
