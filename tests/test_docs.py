"""The documentation site builds as CI builds it: `mkdocs build --strict` (every warning an
error: links to pages and anchors that do not exist, docstrings that do not match their
signatures, a snippet that is missing), the HTTP API page rendered from the app's own
OpenAPI schema, the Python API reference from the docstrings. The README's links into the
docs point at files that exist."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from dexdash.api.app import create_app
from dexdash.api.settings import Settings

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    if importlib.util.find_spec("mkdocs") is None:
        pytest.fail('mkdocs is not installed: pip install -e ".[docs]" (as .ci/run does)')
    site_dir = tmp_path_factory.mktemp("docs") / "site"
    build = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site_dir)],
        cwd=REPO,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, f"mkdocs build --strict failed:\n{build.stderr}"
    return site_dir


def test_the_http_api_page_is_the_schema_of_the_app(site, tmp_path):
    served = create_app(Settings(runs_dir=tmp_path / "runs")).openapi()
    written = json.loads((site / "reference" / "openapi.json").read_text())
    assert written["paths"].keys() == served["paths"].keys()
    page = (site / "reference" / "http-api" / "index.html").read_text()
    for path, item in served["paths"].items():
        for method in item:
            assert f"{method.upper()} {path}" in page
    assert "JobCreate" in page


def test_the_python_api_page_documents_every_export(site):
    import dexdash

    page = (site / "reference" / "python-api" / "index.html").read_text()
    for name in dexdash.__all__:
        assert f"dexdash.{name}" in page, name
    assert "Raises" in page and "Example" in page


def test_the_benchmarks_and_parity_tables_are_in_the_site(site):
    benchmarks = (site / "reference" / "benchmarks" / "index.html").read_text()
    assert "bench/bench_env.py" in benchmarks
    parity = (site / "reference" / "parity" / "index.html").read_text()
    assert "robomimic -&gt; dexdash" in parity


def test_the_readme_links_into_the_docs_resolve():
    readme = (REPO / "README.md").read_text()
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", readme)
    local = [t for t in targets if "://" not in t]
    assert any(t.startswith("docs/") for t in local)
    missing = [t for t in local if not (REPO / t).exists()]
    assert not missing, f"README.md links to files that do not exist: {missing}"
