"""docs/drive.md's tables, the notebook page's and the model card's evaluation are what the committed reports render
(docs/figures/drive_figures.py, sim.evaluate.table): a number typed by hand, or a report changed without the page,
fails here."""

import importlib.util
import json
from pathlib import Path

from linkvla.sim.evaluate import table as eval_table

ROOT = Path(__file__).resolve().parents[2]


def _figures():
    spec = importlib.util.spec_from_file_location("drive_figures", ROOT / "docs" / "figures" / "drive_figures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_table_in_the_page_is_rendered_from_its_report():
    figures, page = _figures(), (ROOT / "docs" / "drive.md").read_text()
    for table in (figures.main_table(), figures.same_routes_table(), figures.curve_table(), figures.extras_table(),
                  figures.service_table(), figures.time_table(),
                  figures.noise_table()):
        assert table in page, f"docs/drive.md lacks this table as the reports render it:\n{table}"


def test_every_table_in_the_notebook_page_is_rendered_from_its_report():
    figures = _figures()
    page = (ROOT / "docs" / "notebook" / "2026-12-22-closed-loop-recipes.md").read_text()
    for name in figures.NOTEBOOK_TABLES:
        table = getattr(figures, name)()
        assert table in page, f"the notebook page lacks {name} as the reports render it:\n{table}"


def test_the_model_cards_evaluation_is_rendered_from_its_report():
    report = json.loads((ROOT / "docs" / "reports" / "eval" / "default.json").read_text())
    card = (ROOT / "docs" / "model-card.md").read_text()
    assert eval_table(report["results"]) in card, "docs/model-card.md lacks the default's linkvla-eval table as its report renders it"
