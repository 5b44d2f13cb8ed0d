"""The docs' deterministic figures, from the code (``make docs`` writes, ``test_docs.py`` checks).

Three kinds:

* **generated pages**: docs/reference/*.md (nodes, CLI, topics) are the output of
  :mod:`test.reference_pages` as a whole; ``make docs`` rewrites them.
* **generated blocks**: a table between ``<!-- BEGIN GENERATED name ... -->`` and
  ``<!-- END GENERATED name -->`` is the output of a function (the parameter table of docs/ROS.md
  from the nodes' declarations). ``make docs`` (``python -m test.docs_check``) rewrites them; the
  test fails until it ran.
* **quoted figures**: a sentence of a doc that quotes a deterministic result (an RMSE of the
  golden table, a pole, a saturation share). Each is registered in :data:`FIGURES` with the code
  that produces it; the test formats the sentence from the code and looks for it in the doc.
  When it fails, the message shows the sentence as the code has it now: put it in the doc
  (line breaks and indentation do not count).

Timing figures are not here (they vary with the machine): each names its command, machine, date
and commit in the doc (docs/TESTING.md, "Figures").
"""
from __future__ import annotations

import functools
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

REPO = Path(__file__).resolve().parents[1]


# -- generated blocks ---------------------------------------------------------------------------
def _parameters() -> str:
    from pneumatic_control.nodes.param_table import markdown_table

    return markdown_table()


#: (file, block name) -> function returning the block's text.
BLOCKS: dict[tuple[str, str], Callable[[], str]] = {
    ("docs/ROS.md", "parameters"): _parameters,
}


def _block_re(name: str) -> re.Pattern[str]:
    return re.compile(rf"(<!-- BEGIN GENERATED {re.escape(name)}\b[^>]*-->\n)(.*?)(<!-- END GENERATED {re.escape(name)} -->)",
                      re.S)


def generated(path: str, name: str) -> str:
    """What the code makes of a generated block now."""
    return BLOCKS[(path, name)]().rstrip("\n")


def block(path: str, name: str) -> str | None:
    """The text of a generated block as the doc has it (None if the markers are missing)."""
    m = _block_re(name).search((REPO / path).read_text())
    return m.group(2).rstrip("\n") if m else None


def write_blocks() -> list[str]:
    """Rewrite every generated block; returns the blocks that changed."""
    changed = []
    for (path, name), fn in BLOCKS.items():
        p = REPO / path
        text = p.read_text()
        m = _block_re(name).search(text)
        if m is None:
            raise SystemExit(f"{path}: no markers for the generated block {name!r}")
        new = fn().rstrip("\n")
        if m.group(2).rstrip("\n") != new:
            p.write_text(text[:m.start(2)] + new + "\n" + text[m.end(2):])
            changed.append(f"{path}:{name}")
    return changed


# -- quoted figures -------------------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def comparison() -> dict[str, Any]:
    from test.pneumatic_control.core.golden import compare_json

    return compare_json()


def row(case: str, controller: str, paper: bool = False) -> dict[str, Any]:
    return next(r for r in comparison()["rows"] if r["case"] == case and r["controller"] == controller
                and r["preset"].startswith("paper") == paper)


def _mm(x: float, digits: int = 4) -> str:
    return f"{1e3 * x:.{digits}f}"


def _poles(preset: str, sep: str = ", ") -> str:
    """The preset's BSMC poles (rad/s), slowest first; a complex pair as ``a +- bj``."""
    from pneumatic_control.core.controllers import BSMC_PRESETS, bsmc_poles

    def num(x: float) -> str:
        return f"{x:.1f}".removesuffix(".0")

    return sep.join(num(p.real) if p.imag == 0 else f"{num(p.real)} +- {num(p.imag)}j"
                    for p in bsmc_poles(BSMC_PRESETS[preset])[::-1] if p.imag >= 0)


def _on_time_only() -> dict[str, str]:
    """The first presets (tuned on time only) of docs/ROS.md, on time and one sample late, as the
    loop of their time ran them (no friction feedforward, no flow-gain estimate)."""
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_control.core.simulate import simulate

    g = {"k1": 43.8, "k2": 29.8, "k3": 74.9, "c1": 2.26e4, "c2": 131.0, "friction_velocity": 0.0}
    sc = get_scenario("1")
    on = simulate(sc, "bsmc", gains=g, eso_bandwidth=74.7, adaptation=False).metrics["rmse_m"]
    late = simulate(sc, "bsmc", gains=g, eso_bandwidth=74.7, latency=0.005, adaptation=False).metrics["rmse_m"]
    return {"on": _mm(on), "late": _mm(late, 2)}


def _bandwidth_100(case: str) -> str:
    from pneumatic_control.cli.sim import metrics_table
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_control.core.simulate import simulate

    return metrics_table(simulate(get_scenario(case), "bsmc", preset="bandwidth-100").metrics)


def _identified_table(change: str) -> str:
    """Table A of docs/ROBUSTNESS.md for one changed plant (``bench/bench_ident.py``): the
    identification run simulated and fitted in memory (the bag path gives the same numbers,
    test_bag_simulated.py)."""
    from pneumatic_control.cli.identify import estimates_dict, truth_table
    from pneumatic_control.core import identify as idf
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_control.core.simulate import simulate
    from pneumatic_sim.params import P_ATM

    sc = get_scenario("ident")
    p = sc.plant
    changes = {"all three": {"mass": 4.0 * p.mass, "supply_pressure": 5.0e6 + P_ATM,
                             "sonic_conductance": 0.7 * p.sonic_conductance}}[change]
    true = p.replace(**changes)
    r = simulate(sc, "pid", plant=true)
    d = idf.IdentData(sc.dt, r["position"], r["pressure_1"], r["pressure_2"], r["voltage"])
    return truth_table(estimates_dict(idf.identify(d, p)), true)


@functools.lru_cache(maxsize=1)
def _case1_mass() -> dict[str, str]:
    """The mass `pneumatic identify bags/case1_bsmc_10s` gives (docs/ROBUSTNESS.md)."""
    from pneumatic_control.bag.reader import open_bag
    from pneumatic_control.bag.segments import measurement_segments
    from pneumatic_control.core.identify import identify
    from pneumatic_control.core.scenarios import get_scenario

    e = identify(measurement_segments(open_bag(REPO / "bags/case1_bsmc_10s")).data,
                 get_scenario("1").plant).estimates["mass"]
    return {"m": f"{e.value:.2f}", "s": f"{e.std:.2f}", "r": f"{100 * e.rel_std:.0f}"}


def _why_table(case: str, preset: str | None) -> str:
    """A table of `bench/robust_why.py [--case C] [--preset P]` (docs/ROBUSTNESS.md)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("robust_why", REPO / "bench/robust_why.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.table(case, preset)


@dataclass(frozen=True)
class Figure:
    path: str  #: the doc
    what: str  #: what the figure is
    text: Callable[[], str]  #: the doc's sentence (or table) as the code produces it


def _sentence(template: str, **values: Callable[[], Any]) -> Callable[[], str]:
    return lambda: template.format(**{k: v() for k, v in values.items()})


def _average_reduction() -> str:
    return f"{comparison()['average_over_experiment_cases']['rmse_m']['reduction_of_averages_percent']:.2f}"


def _comparison_table() -> str:
    from pneumatic_control.cli.sim import comparison_markdown

    return comparison_markdown(comparison())


def _sat(case: str) -> str:
    return f"{100.0 * row(case, 'bsmc', paper=True)['metrics']['saturation_fraction']:.1f}"


FIGURES = (
    Figure("README.md", "case 1 RMSE, both controllers",
           _sentence("| case 1 RMSE (goal 0.5 mm) | {b} mm | {p} mm | |",
                     b=lambda: _mm(row("1", "bsmc")["metrics"]["rmse_m"]),
                     p=lambda: _mm(row("1", "pid")["metrics"]["rmse_m"]))),
    Figure("README.md", "average RMSE reduction, cases 1-4",
           _sentence("| average RMSE over cases 1-4, reduction by BSMC+ESO (goal 90 %) | {r} % | | 77.04 % |",
                     r=_average_reduction)),
    Figure("README.md", "Eq. 34 of the simulation case, both controllers",
           _sentence('| simulation case, the paper\'s Eq. 34 "RMSE" | {b} mm | {p} mm |',
                     b=lambda: _mm(row("sim", "bsmc")["metrics"]["paper_rmse_m"]),
                     p=lambda: _mm(row("sim", "pid")["metrics"]["paper_rmse_m"]))),
    Figure("docs/RESULTS.md", "the comparison table", _comparison_table),
    Figure("docs/RESULTS.md", "poles of the paper's gains",
           _sentence("(Table 2: {t2} rad/s; Table 5: {t5} rad/s)", t2=lambda: _poles("paper-sim"),
                     t5=lambda: _poles("paper-experiment"))),
    *(Figure("docs/RESULTS.md", f"bandwidth-100 on case {c}", functools.partial(_bandwidth_100, c))
      for c in ("1", "2", "3", "4", "sim")),
    Figure("docs/PAPER.md", "Eq. 34 of the simulation case, PID",
           _sentence("| PID | 5.21 mm | {v} mm | yes: within 7 % |",
                     v=lambda: _mm(row("sim", "pid")["metrics"]["paper_rmse_m"]))),
    Figure("docs/PAPER.md", "Eq. 34 of the simulation case, BSMC",
           _sentence("| BSMC+ESO | 0.152 mm | {v} mm | **no**: 30 times the paper's |",
                     v=lambda: _mm(row("sim", "bsmc")["metrics"]["paper_rmse_m"]))),
    Figure("docs/PAPER.md", "Eq. 34 reduction over cases 1-4",
           _sentence("Eq. 34 figure over cases 1-4 by BSMC+ESO is {r} % in the project",
                     r=lambda: f"{comparison()['average_over_experiment_cases']['paper_rmse_m']['reduction_of_averages_percent']:.2f}")),
    Figure("docs/PAPER.md", "poles of Tables 2 and 5",
           _sentence("Table 2 gives {t2} rad/s. Table 5 gives {t5} rad/s", t2=lambda: _poles("paper-sim"),
                     t5=lambda: _poles("paper-experiment"))),
    Figure("docs/PAPER.md", "poles of the tuned presets",
           _sentence("their poles are {p} rad/s (`200hz`) and {s} rad/s (`200hz-sim`)",
                     p=lambda: _poles("200hz", " and "), s=lambda: _poles("200hz-sim", " and "))),
    Figure("docs/PAPER.md", "saturation with the paper's gains",
           _sentence("saturate the valve in {c1} % of the samples of case 1, and the Table 2 gains in {sim} %",
                     c1=lambda: _sat("1"), sim=lambda: _sat("sim"))),
    Figure("docs/ROS.md", "first (on-time) presets, on time and late",
           _sentence("went from {on} mm to {late} mm RMSE", on=lambda: _on_time_only()["on"],
                     late=lambda: _on_time_only()["late"])),
    Figure("docs/ROS.md", "current preset on time and late",
           _sentence("the current `200hz` BSMC gives {on} mm on time and {late} mm with every command late",
                     on=lambda: _mm(row("1", "bsmc")["metrics"]["rmse_m"]),
                     late=lambda: _mm(row("1", "bsmc")["rmse_one_sample_late_m"]))),
    Figure("docs/ROBUSTNESS.md", "identification of mass x4, 5 MPa and conductance x0.7 at once",
           functools.partial(_identified_table, "all three")),
    Figure("docs/ROBUSTNESS.md", "the mass from a case 1 recording",
           _sentence("gives {m} kg with a standard error of {s} kg ({r} %)", m=lambda: _case1_mass()["m"],
                     s=lambda: _case1_mass()["s"], r=lambda: _case1_mass()["r"])),
    *(Figure("docs/ROBUSTNESS.md", f"bench/robust_why.py table, case {c}, BSMC preset {p or 'default'}",
             functools.partial(_why_table, c, p)) for c, p in (("1", "200hz-nominal"), ("1", None), ("4", None))),
    Figure("docs/ROS.md", "offline RMSE of the bench case",
           _sentence("offline RMSE {v} mm", v=lambda: _mm(row("1", "bsmc")["metrics"]["rmse_m"]))),
)


def _squash(text: str) -> str:
    return " ".join(text.split())


def quoted(figure: Figure) -> bool:
    """The doc holds the figure's text (line breaks and indentation aside)."""
    return _squash(figure.text()) in _squash((REPO / figure.path).read_text())


def main() -> int:
    from pneumatic_control.nodes.env import apply_isolated_env

    apply_isolated_env()  # the parameter table builds nodes: localhost discovery, own domain
    from test.reference_pages import write_pages

    pages = write_pages()
    print("generated pages: " + (", ".join(pages) + " rewritten" if pages else "up to date"))
    changed = write_blocks()
    print("generated blocks: " + (", ".join(changed) + " rewritten" if changed else "up to date"))
    stale = [f for f in FIGURES if not quoted(f)]
    for f in stale:
        print(f"{f.path}: {f.what} is not what the code gives now; the code says:\n{f.text()}\n")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
