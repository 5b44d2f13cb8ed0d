"""The docs check: generated reference pages, generated blocks and quoted figures equal what the
code produces now (test/docs_check.py, test/reference_pages.py; ``make docs`` rewrites the pages
and blocks and prints stale sentences)."""
from __future__ import annotations

import pytest

from test import docs_check, reference_pages


@pytest.mark.parametrize("path", sorted(reference_pages.PAGES))
def test_reference_page_is_current(path):
    page = docs_check.REPO / path
    assert page.exists() and page.read_text() == reference_pages.PAGES[path](), (
        f"{path} is not what the code gives now: run `make docs`")


@pytest.mark.parametrize("path, name", sorted(docs_check.BLOCKS))
def test_generated_block_is_current(path, name):
    assert docs_check.block(path, name) == docs_check.generated(path, name), (
        f"{path}: the generated block {name!r} is stale: run `make docs`")


@pytest.mark.parametrize("figure", docs_check.FIGURES, ids=lambda f: f"{f.path}: {f.what}")
def test_quoted_figure_is_what_the_code_gives(figure):
    assert docs_check.quoted(figure), (
        f"{figure.path}: {figure.what} differs from the code; the code says:\n{figure.text()}")
