"""A small table model rendered as GitHub Markdown, booktabs LaTeX and a rich table.

Cells carry their text, a bold flag and marks (``n=2``, a dagger for diverged seeds, a double dagger for
failed ones), so every format shows the same thing in its own syntax.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class Cell:
    text: str = ""
    bold: bool = False
    n_note: str | None = None  # "n=2": fewer seeds than expected
    diverged: str | None = None  # "1/3": seeds that diverged
    failed: str | None = None  # "1": seeds that failed
    marks: str = ""  # superscript marks: + / − (against ON), ≡A (identical to other cells), lb (threshold at tau_lb)


@dataclass
class Table:
    name: str  # file stem: table1, pseudo_labels, ...
    title: str
    header: list[str]
    rows: list[list[Cell]]
    caption: str
    align: str  # one letter per column: l, c, r
    breaks: set[int] = field(default_factory=set)  # a rule before these row indices
    notes: list[str] = field(default_factory=list)  # printed under the table
    long: bool = False  # LaTeX: a longtable that breaks across pages instead of a floating table
    wide: bool = False  # LaTeX: many columns: script size, narrow column gaps


def fmt_value(v: float, decimals: int) -> str:
    return f"{v:.{decimals}f}"


def decimals_for(v: float) -> int:
    """Two decimals, or two significant digits for values below 0.1 (0.07 -> 0.070)."""
    a = abs(v)
    if a == 0 or not math.isfinite(a) or a >= 0.1:
        return 2
    return min(6, 1 - math.floor(math.log10(a)))


def sig_decimals(v: float, digits: int = 3) -> int:
    """Decimals that show ``v`` with ``digits`` significant digits (0 to 6)."""
    a = abs(v)
    if a == 0 or not math.isfinite(a):
        return 2
    return max(0, min(6, digits - 1 - math.floor(math.log10(a))))


def ci_text(mean: float, low: float, high: float) -> str:
    """``91.4 [75.2, 107.5]``: the mean with three significant digits, its interval with as many decimals."""
    if not math.isfinite(mean):
        return "—"
    d = sig_decimals(mean)
    if not (math.isfinite(low) and math.isfinite(high)):
        return fmt_value(mean, d)
    return f"{fmt_value(mean, d)} [{fmt_value(low, d)}, {fmt_value(high, d)}]"


def mean_std_text(mean: float, std: float | None) -> str:
    d = decimals_for(mean)
    if std is None or not math.isfinite(std):
        return fmt_value(mean, d)
    return f"{fmt_value(mean, d)} ± {fmt_value(std, d)}"


# --------------------------------------------------------------------------------------------- Markdown


def _md_escape(s: str) -> str:
    return s.replace("|", "\\|")


def _with_plain_marks(c: Cell, s: str, bold: str, sup: str = " {}") -> str:
    """``s`` (the cell's text as the target writes it) in ``bold`` (a template) when the cell is bold, then the
    cell's n note, † and ‡ counts as plain text (Markdown and rich)."""
    if c.bold and s:
        s = bold.format(s)
    if c.marks:
        s += sup.format(c.marks)
    if c.n_note:
        s += f" ({c.n_note})"
    if c.diverged:
        s += f" †{c.diverged}"
    if c.failed:
        s += f" ‡{c.failed}"
    return s


def md_cell(c: Cell) -> str:
    return _with_plain_marks(c, _md_escape(c.text), "**{}**", "<sup>{}</sup>")


def to_markdown(t: Table, heading: bool = True) -> str:
    align = {"l": ":---", "c": ":---:", "r": "---:"}
    lines = [f"### {t.title}", ""] if heading else []
    lines.append("| " + " | ".join(_md_escape(h) for h in t.header) + " |")
    lines.append("| " + " | ".join(align[a] for a in t.align) + " |")
    for row in t.rows:
        lines.append("| " + " | ".join(md_cell(c) for c in row) + " |")
    lines += ["", t.caption]
    if t.notes:
        lines += [""] + [f"- {n}" for n in t.notes]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------ LaTeX

_TEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
                "<": r"$<$", ">": r"$>$", "|": r"$|$"}
_TEX_SYMBOLS = {"±": r"$\pm$", "→": r"$\rightarrow$", "×": r"$\times$", "τ": r"$\tau$", "ρ": r"$\rho$",
                "≤": r"$\leq$", "≥": r"$\geq$", "—": "---", "–": "--", "†": r"$^\dagger$", "‡": r"$^\ddagger$",
                "✓": "yes", "✗": "no", "⁻": "-", "³": "3", "≡": r"$\equiv$", "−": r"$-$", "≠": r"$\neq$"}


def tex_escape(s: str) -> str:
    out = []
    for ch in s:
        if ch in _TEX_SPECIAL:
            out.append(_TEX_SPECIAL[ch])
        elif ch in _TEX_SYMBOLS:
            out.append(_TEX_SYMBOLS[ch])
        elif ord(ch) < 128:
            out.append(ch)
        else:
            out.append("?")  # never emit a character a plain pdflatex cannot typeset
    return "".join(out)


def tex_cell(c: Cell) -> str:
    s = tex_escape(c.text)
    if c.bold and s:
        s = rf"\textbf{{{s}}}"
    if c.marks:
        s += rf"\textsuperscript{{{tex_escape(c.marks)}}}"
    if c.n_note:
        s += rf"\,({tex_escape(c.n_note)})"
    if c.diverged:
        s += rf"$^{{\dagger\,{c.diverged}}}$"
    if c.failed:
        s += rf"$^{{\ddagger\,{c.failed}}}$"
    return s


def _tex_head(t: Table) -> str:
    return " & ".join(rf"\textbf{{{tex_escape(h)}}}" for h in t.header) + r" \\"


def _tex_body(t: Table) -> list[str]:
    """The rows, with a rule before each row that starts a section (``t.breaks``)."""
    lines = []
    for i, row in enumerate(t.rows):
        if i in t.breaks and i > 0:
            lines.append(r"\midrule")
        lines.append(" & ".join(tex_cell(c) for c in row) + r" \\")
    return lines


def to_latex(t: Table) -> str:
    """A ``table`` environment with booktabs rules (needs booktabs; a long table needs longtable too)."""
    if t.long:
        return _to_longtable(t)
    lines = [
        r"\begin{table}[htbp]",
        r"\centering",
        r"\small",
        rf"\caption{{{tex_escape(t.caption)}}}",
        rf"\label{{tab:{t.name}}}",
        rf"\begin{{tabular}}{{{t.align}}}",
        r"\toprule",
        _tex_head(t),
        r"\midrule",
        *_tex_body(t),
        r"\bottomrule",
        r"\end{tabular}",
    ]
    if t.notes:
        lines.append(r"\par\smallskip\footnotesize")
        lines += [tex_escape(n) + r"\par" for n in t.notes]
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def _to_longtable(t: Table) -> str:
    head = _tex_head(t)
    lines = [
        r"{\scriptsize\setlength{\tabcolsep}{3pt}" if t.wide else r"{\small",
        rf"\begin{{longtable}}{{{t.align}}}",
        rf"\caption{{{tex_escape(t.caption)}}}\label{{tab:{t.name}}} \\",
        r"\toprule", head, r"\midrule", r"\endfirsthead",
        r"\toprule", head, r"\midrule", r"\endhead",
        r"\bottomrule", r"\endlastfoot",
        *_tex_body(t),
        r"\end{longtable}",
        r"}",
    ]
    return "\n".join(lines) + "\n"


def latex_document(title: str, preamble_text: list[str], inputs: list[str]) -> str:
    """A standalone driver that compiles with pdflatex and \\input{}s the table files."""
    body = [tex_escape(p) + r"\par\medskip" for p in preamble_text]
    return "\n".join([
        r"\documentclass[10pt]{article}",
        r"\usepackage[margin=1.5cm,a4paper]{geometry}",
        r"\usepackage{booktabs}",
        r"\usepackage{longtable}",
        r"\begin{document}",
        rf"\section*{{{tex_escape(title)}}}",
        *body,
        *[rf"\input{{{name}}}" for name in inputs],
        r"\end{document}",
        "",
    ])


# ------------------------------------------------------------------------------------------------- rich


def to_rich(t: Table):
    """A rich table (the caption is left to the caller: rich would wrap it to the table's width)."""
    from rich.table import Table as RichTable  # noqa: PLC0415

    justify = {"l": "left", "c": "center", "r": "right"}
    rt = RichTable(title=t.title)
    for h, a in zip(t.header, t.align):
        rt.add_column(h, justify=justify[a])
    for i, row in enumerate(t.rows):
        parts = [_with_plain_marks(c, c.text, "[bold]{}[/bold]") for c in row]
        rt.add_row(*parts, end_section=(i + 1) in t.breaks)
    return rt
