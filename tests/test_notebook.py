"""The quickstart notebook runs top to bottom (so it cannot rot)."""

import os

import nbformat
import pytest
from nbclient import NotebookClient

pytestmark = pytest.mark.slow  # end to end: left out of the fast tier

HERE = os.path.dirname(__file__)


def test_quickstart_notebook_executes(tmp_path):
    path = os.path.join(HERE, "..", "notebooks", "quickstart.ipynb")
    nb = nbformat.read(path, as_version=4)
    NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert os.path.exists(tmp_path / "quickstart_trajectory.png")
