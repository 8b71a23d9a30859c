# JupyterLab for the book's chapters: `make lab` runs `jupyter lab --config=lab/jupyter_lab_config.py`.
# Jupytext (its server extension is installed with it) serves every book/*.md as a notebook and saves it back to
# the same MyST Markdown file; jupytext.toml at the repository root says how it writes them. overrides.json, in
# this folder, makes a double click on a .md file open it as a notebook.
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

c.ServerApp.root_dir = str(ROOT)                       # noqa: F821 (`c` is the config traitlets passes in)
c.ContentsManager.preferred_dir = "book"               # noqa: F821 the file browser opens on the chapters
c.LabApp.app_settings_dir = str(ROOT / "lab")          # noqa: F821 overrides.json: default viewer of .md files
