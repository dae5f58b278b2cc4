"""The example notebooks run as a user runs them: each is executed top to bottom in a fresh
Jupyter kernel (nbclient), so a notebook that no longer works fails the suite. The copies
in the repository keep no outputs."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "examples" / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_the_notebook_runs_and_is_kept_without_outputs(path, tmp_path):
    notebook = nbformat.read(path, as_version=4)
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code), (
        f"{path.name} is committed with outputs; clear them"
    )
    NotebookClient(
        notebook,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    ).execute()
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "success rate" in text
    if path.stem == "run_policy":
        assert "observation keys" in text
        assert any("<video" in str(o.get("data", {})) for o in outputs)  # the video inline
        assert any("image/png" in o.get("data", {}) for o in outputs)  # the plot
        assert (tmp_path / "rollout.mp4").stat().st_size > 0
    else:  # serve_jobs: a refused field, a followed job, a comparison
        assert "refused:" in text and "completed: 6 of 6 completed" in text
        assert "denoising steps 2" in text
