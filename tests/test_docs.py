"""The documentation: the site builds strictly, links resolve, nothing points outside the
repository, the model page has its sections, and the README's figures come from the benchmarks.

mkdocs is a dependency of the test run (the ``docs`` extra that CI installs): a missing mkdocs
fails here rather than skipping the build.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import mkdocs  # noqa: F401 (the docs extra must be installed: no silent skip)
import pytest

from flexarm import cli, simulation

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
README = ROOT / "README.md"
PAGES = sorted(DOCS.glob("*.md"))
MARKDOWN = [README, *PAGES]

#: The sections of docs/model.md that the code cites as "docs/model.md section N", in order.
MODEL_SECTIONS = {
    1: "geometry and frames",
    2: "kinematics",
    3: "dynamics",
    4: "accelerometer",
    5: "effects",
    6: "paths",
    7: "feed-forward",
    8: "controller and simulation loop",
    9: "parameters",
    10: "scenarios and outputs",
}

#: Directories that are not part of the repository's content (tools' caches, environments).
SKIP_DIRS = {".git", ".venv", "venv", "__pycache__", ".pytest_cache", ".hypothesis", "build", "dist",
             "site", ".mypy_cache", ".ruff_cache"}
TEXT_SUFFIXES = {".py", ".md", ".toml", ".yml", ".yaml", ".cfg", ".txt", ".json", ".csv", ".js", ""}


def repository_files() -> list[Path]:
    out = []
    for dirpath, dirnames, filenames in os.walk(ROOT):
        dirnames[:] = [d for d in dirnames if d not in SKIP_DIRS and not d.endswith(".egg-info")]
        out += [Path(dirpath) / f for f in filenames if Path(f).suffix in TEXT_SUFFIXES and f not in SKIP_DIRS]
    return out


def without_code(text: str) -> str:
    """Markdown with fenced blocks and inline code removed (links in code are not links)."""
    text = re.sub(r"^(```|~~~).*?^\1", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def github_slug(heading: str) -> str:
    """The anchor a code host gives a heading (lower case, punctuation dropped, spaces to '-')."""
    text = re.sub(r"[`*_$\\]", "", heading).strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", page.read_text("utf-8"), flags=re.S | re.M)
    return {github_slug(h) for h in re.findall(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, flags=re.M)}


# -- the site ---------------------------------------------------------------------------------


def test_site_builds_strictly(tmp_path):
    """mkdocs build --strict: every page, link, anchor, figure and API reference resolves."""
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
         "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, env=env, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    site = tmp_path / "site"
    for page in ("model", "cli", "api", "formats", "batch", "estimators", "controllers", "errors"):
        assert (site / page / "index.html").is_file(), page
    # the command-line reference was generated from the parser, with every command's options
    html = (site / "cli" / "index.html").read_text("utf-8")
    assert "--keep-signals" in html and "--exaggerate" in html and "flexarm-cli-reference" not in html
    # the API reference holds the public functions, with the Sphinx roles removed
    api = (site / "api" / "index.html").read_text("utf-8")
    assert "flexarm.simulation.simulate" in api and "flexarm.kinematics.inverse" in api
    assert ":func:" not in api and ":class:" not in api
    # math is MathML drawn at build time, inline and as blocks, with no TeX left for a script
    model = (site / "model" / "index.html").read_text("utf-8")
    assert re.search(r'<span class="arithmatex"><math [^>]*display="inline"', model)
    assert re.search(r'<div class="arithmatex"><math [^>]*display="block"', model)
    assert 'class="arithmatex">\\(' not in model and 'class="arithmatex">\\[' not in model
    # and the site loads nothing from the network: no script, stylesheet or font from another host
    for page in site.rglob("*.html"):
        external = re.findall(r'<(?:script|link)[^>]+(?:src|href)="(?:https?:)?//[^"]+"', page.read_text("utf-8"))
        assert not external, (page.relative_to(site), external[:3])


def test_every_page_is_in_the_navigation():
    text = (ROOT / "mkdocs.yml").read_text("utf-8")
    nav = set(re.findall(r":\s*(\S+\.md)\s*$", text, flags=re.M))
    assert nav == {p.name for p in PAGES}


def test_cli_page_names_every_command():
    parser = cli._parser()
    sub = next(a for a in parser._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    table = set(re.findall(r"^\| `flexarm (\w+)`", (DOCS / "cli.md").read_text("utf-8"), flags=re.M))
    assert table == set(sub.choices)


# -- links and references -----------------------------------------------------------------------


@pytest.mark.parametrize("page", MARKDOWN, ids=[str(p.relative_to(ROOT)) for p in MARKDOWN])
def test_relative_links_resolve(page):
    """Every relative link of README.md and docs/*.md names a file of the repository (and an
    existing heading, for an anchor into a Markdown file)."""
    for target in LINK.findall(without_code(page.read_text("utf-8"))):
        if re.match(r"^[a-z]+:", target):
            continue
        path_part, _, anchor = target.partition("#")
        dest = (page.parent / path_part).resolve() if path_part else page
        assert dest.is_relative_to(ROOT), f"{page.name}: {target} leaves the repository"
        assert dest.exists(), f"{page.name}: {target} does not exist"
        if anchor and dest.suffix == ".md":
            assert anchor in anchors(dest), f"{page.name}: no heading #{anchor} in {dest.name}"


def test_nothing_refers_outside_the_repository():
    """No file names the specification or the shared folder the project was developed beside."""
    forbidden = re.compile("|".join((r"\.\./shared", "/wo" + "rk/", "SPEC" + r"\.md", "SPEC" + " section",
                                     "shared/" + "seeds")))
    hits = []
    for f in repository_files():
        try:
            text = f.read_text("utf-8")
        except UnicodeDecodeError:
            continue
        for m in forbidden.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            hits.append(f"{f.relative_to(ROOT)}:{line}: {m.group(0)}")
    assert not hits, hits


# -- the model page ------------------------------------------------------------------------------


def model_headings() -> list[tuple[int, str]]:
    text = re.sub(r"^```.*?^```", "", (DOCS / "model.md").read_text("utf-8"), flags=re.S | re.M)
    return [(int(n), t.strip().lower()) for n, t in re.findall(r"^## (\d+)\. (.+)$", text, flags=re.M)]


def test_model_page_has_the_cited_sections_in_order():
    headings = model_headings()
    numbers = [n for n, _ in headings]
    assert numbers == list(range(1, len(numbers) + 1))
    assert dict(headings[: len(MODEL_SECTIONS)]) == MODEL_SECTIONS


def test_citations_name_existing_sections():
    """Every "docs/model.md section(s) N[, M and K]" in the code and the docs names a section."""
    existing = {n for n, _ in model_headings()}
    cited = re.compile(r"docs/model\.md sections? ((?:\d+(?:, | and )?)+)")
    bad = []
    for f in repository_files():
        try:
            text = f.read_text("utf-8")
        except UnicodeDecodeError:
            continue
        for m in cited.finditer(text):
            numbers = {int(n) for n in re.findall(r"\d+", m.group(1))}
            if not numbers <= existing:
                bad.append(f"{f.relative_to(ROOT)}: {m.group(0)}")
    assert not bad, bad


def test_model_page_states_the_integration_the_code_does():
    """docs/model.md section 8 quotes the RK4 sub-steps of the default sample period and the rule's constants."""
    from flexarm import _kernel
    from flexarm.parameters import RobotParameters

    ts = 1e-3
    n = simulation.substeps(ts, RobotParameters.nominal())
    text = re.sub(r"\s+", " ", (DOCS / "model.md").read_text("utf-8"))
    assert f"{n} steps of {ts / n * 1e3:g} ms at $T_s$ = 1 ms" in text
    assert f"`simulation.FRICTION_STEP` = {simulation.FRICTION_STEP:g}" in text
    assert f"`simulation.SPRING_STEP` = {simulation.SPRING_STEP:g}" in text
    assert f"`_kernel.REFINE` = {_kernel.REFINE}" in text


# -- the README ------------------------------------------------------------------------------------


def readme_block() -> str:
    text = README.read_text("utf-8")
    begin = re.search(r"<!-- benchmarks:.*?-->", text)
    end = text.index("<!-- /benchmarks -->")
    assert begin is not None and begin.end() < end
    return text[begin.end():end]


#: A figure: a number not inside a word or a version, a ratio's trailing "x" allowed ("1.56x faster").
NUMBER = re.compile(r"(?<![\w.])\d+(?:\.\d+)?(?=x\b|(?![\w.]*\w))")


def test_readme_figures_come_from_the_benchmark_results():
    """Every number in the README's benchmark block appears in benchmarks/RESULTS.md."""
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text("utf-8")
    shown = re.sub(r"<!--.*?-->", "", text, flags=re.S)  # the page as read: not the README lines it keeps
    results = set(NUMBER.findall(shown))
    block = re.sub(r"\[[^\]]*\]\([^)]*\)", "", readme_block())  # not the link to RESULTS.md
    numbers = NUMBER.findall(block)
    assert len(numbers) >= 5
    missing = [n for n in numbers if n not in results]
    assert not missing, f"README figures not in benchmarks/RESULTS.md: {missing}"


def test_readme_quotes_no_timing_outside_the_block():
    """Timings and speed ratios live only in the generated block, so they cannot go stale."""
    text = README.read_text("utf-8").replace(readme_block(), "")
    timing = re.compile(r"\b\d+(?:\.\d+)?\s?(?:ms|s|min|minutes|seconds|x|times)\b(?![/^])")
    assert timing.findall(without_code(text)) == []


def test_readme_test_command_is_the_ci_command():
    """.ci/run runs the README's test command (the line after its comment saying so)."""
    lines = (ROOT / ".ci" / "run").read_text("utf-8").splitlines()
    marker = next(i for i, line in enumerate(lines) if line.startswith("# The README's test command"))
    assert lines[marker + 1].strip() in README.read_text("utf-8")


def test_model_page_quotes_the_numbers_the_code_gives():
    """The behaviour figures of docs/model.md, recomputed by docs/measure.py (the quick ones)."""
    sys.path.insert(0, str(DOCS))
    try:
        import measure
    finally:
        sys.path.remove(str(DOCS))
    text = re.sub(r"\s+", " ", (DOCS / "model.md").read_text("utf-8"))
    quoted = []

    rest = measure.rest_state()
    quoted += [f"{rest['dq'][0] * 1e3:.2f} mrad (joint 1, inside", f"{rest['dq'][1] * 1e3:.2f} mrad (joint 2, beyond",
               "$u_m$ = ({:.2f}, {:.2f}) N m".format(*rest["um0"]).replace("-", "−")]
    k3, m0 = measure.spring_constants()
    quoted.append("$m_0$ = ({:.0f}, {:.0f}) N m".format(*m0))
    quoted.append("measured {:.2f} Hz and {:.2f} Hz".format(*measure.locked_motor_resonances(rest["qa"])))
    (f1, z1), (f2, z2) = measure.free_motor_modes()
    quoted.append(f"{f1:.2f} Hz (damping ratio {z1:.3f}) and {f2:.2f} Hz ({z2:.3f})")
    rho, ((f1, z1), (f2, z2)) = measure.closed_loop()
    quoted.append(f"(spectral radius {rho:.4f}) and its flexible modes are at {f1:.2f} Hz (damping ratio {z1:.3f}) "
                  f"and {f2:.2f} Hz ({z2:.3f})")
    varied = [measure.closed_loop(robot) for robot in measure.varied_robots().values()]
    low = [m[1][0][0] for m in varied]
    high = [m[1][1][0] for m in varied]
    zeta = [z for m in varied for _, z in m[1]]
    quoted.append(f"(spectral radius at most {max(m[0] for m in varied):.4f}), the modes moving to "
                  f"{min(low):.2f}–{max(low):.2f} Hz and {min(high):.2f}–{max(high):.2f} Hz with damping ratios "
                  f"{min(zeta):.3f}–{max(zeta):.3f}")
    quoted.append("$j_m / (f_c \\alpha)$ = {:.3f} and {:.3f} ms".format(*measure.friction_time_constants() * 1e3))
    for name, r in measure.path_table().items():
        quoted.append(f"| {name} | {r['duration']:g} s | ({r['x0']:.2f}, {r['z0']:.2f}) m | {r['speed']:.3f} m/s | "
                      f"{r['acceleration']:.2f} m/s² |")
    runs = measure.run_table()
    ideal = [runs["ideal", p] for p in "ABCD"]
    quoted.append("at most {:.1f}, {:.1f}, {:.1f} and {:.1f} µm on paths A, B, C and D".format(
        *(r["err_max"] * 1e3 for r in ideal)))
    quoted.append("(RMS {:.1f}, {:.1f}, {:.1f}, {:.1f} µm".format(*(r["err_rms"] * 1e3 for r in ideal)))
    quoted.append("reaches {:.0f}, {:.0f}, {:.0f} and {:.0f} Hz".format(*(r["ripple"] for r in ideal)))
    peak = max(ideal, key=lambda r: r["tau_1"])
    assert peak is ideal[3]  # path D
    quoted.append(f"{peak['tau_1']:.1f} N m (joint 1, path D, `ideal`; {runs['sim1', 'D']['tau_1']:.1f} N m in sim1)")
    missing = [q for q in quoted if q not in text]
    assert not missing, f"docs/model.md does not quote what the code gives (run docs/measure.py): {missing}"


def test_figure_script_draws_the_model_figures(tmp_path):
    """docs/figures.py still runs against the code (the committed PNGs are its output)."""
    sys.path.insert(0, str(DOCS))
    try:
        import figures
    finally:
        sys.path.remove(str(DOCS))
    figures.frames_figure(tmp_path / "frames.png")
    figures.model_curves_figure(tmp_path / "model_curves.png")
    for name in ("frames", "model_curves"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
        assert (DOCS / f"{name}.png").is_file()


def test_licence_and_citation_say_what_the_package_says():
    """LICENSE is the MIT text pyproject names; CITATION.cff is valid CFF YAML of this version,
    with the report it implements as a reference, and the README and the model page link it."""
    import tomllib

    import yaml

    import flexarm

    project = tomllib.loads((ROOT / "pyproject.toml").read_text("utf-8"))["project"]
    assert project["license"] == "MIT"
    licence = (ROOT / "LICENSE").read_text("utf-8")
    assert licence.startswith("MIT License") and "WITHOUT WARRANTY OF ANY KIND" in licence
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text("utf-8"))
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "MIT"
    assert cff["version"] == cff["preferred-citation"]["version"] == flexarm.__version__
    report = "http://urn.kb.se/resolve?urn=urn:nbn:se:liu:diva-88970"
    assert [r["number"] for r in cff["references"] if r.get("url") == report] == ["LiTH-ISY-R-3020"]
    for page in (README, DOCS / "model.md"):
        assert report in page.read_text("utf-8"), page
