"""Sphinx configuration of the flexopt documentation.

Build (from the repository root): ``sphinx-build -W --keep-going -b html docs docs/_build/html``.
The problem-file reference, the API pages and the rendered notebooks are written at build time by
the local extension ``docs/_ext/flexopt_docs.py``.
"""

import sys
from importlib import metadata
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(DOCS.parent))  # the source tree's flexopt, also when it is not installed

project = "flexopt"
author = "flexopt developers"
copyright = "flexopt developers"
try:
    release = metadata.version("flexopt")
except metadata.PackageNotFoundError:
    release = "0.1.0"
version = release

extensions = [
    "myst_nb",  # markdown pages (myst-parser) and the notebooks
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "flexopt_docs",
]

# pages and notebooks: markdown through MyST; the notebooks are never executed here (the test suite
# executes them and leaves copies in the cache the extension renders from)
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
nb_execution_mode = "off"
nb_merge_streams = True
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3  # design-notes.md links to its own sections by their GitHub anchors

exclude_patterns = ["_build", "_notebooks", "_ext", "_generated", "Thumbs.db", ".DS_Store"]

# API: numpydoc-style docstrings through napoleon (part of Sphinx: no extra dependency, and a
# section it does not know is rendered as text rather than refused; docutils still fails the -W
# build on markup that does not parse)
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
# parameters and attributes as plain field lists: their type words are text, not cross-references
# to resolve (which cost a third of the build and found several targets for names like "t")
napoleon_use_param = False
napoleon_use_ivar = True
# each module's public names (its __all__); a package's page entry is its docstring only
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the docstrings give the types
autodoc_typehints_format = "short"
autodoc_mock_imports: list[str] = []

html_theme = "furo"
html_title = f"flexopt {release}"
html_static_path: list[str] = []
