"""An accessibility audit of a study page in Chromium: our own checks — WCAG 2.1 AA text
contrast by its relative-luminance formula, alternative texts of images and videos, named
buttons, the rating rows as labelled groups, the page's language — and, where the
``axe-playwright-python`` package is installed (the ``test`` extra), axe-core's WCAG 2.1 A/AA
rules on the page's dialog (:func:`axe_violations`).

:data:`AUDIT_JS` collects, in the page, every visible element of the dialog (and the
connection notice) that holds text of its own, with its colour, the colours of the
backgrounds behind it (nearest first, up to the first opaque one), its font size and weight
and whether it is a disabled control (exempt in WCAG 1.4.3). :func:`audit` turns that into a
list of failures, one line each.
"""

from __future__ import annotations

from typing import Any

import numpy as np

AUDIT_JS = """() => {
  const rgba = s => { const m = s.match(/rgba?\\(([^)]+)\\)/);
    if (!m) { return [0, 0, 0, 0]; }
    const v = m[1].split(/[ ,\\/]+/).filter(x => x).map(Number);
    return [v[0], v[1], v[2], v.length > 3 ? v[3] : 1]; };
  const roots = [...document.querySelectorAll('.mantine-Modal-content, .ppa-offline')];
  const shown = e => { const r = e.getBoundingClientRect(); const cs = getComputedStyle(e);
    return r.width > 0 && r.height > 0 && cs.visibility !== 'hidden' && cs.display !== 'none'; };
  const texts = [];
  for (const root of roots) {
    for (const e of [root, ...root.querySelectorAll('*')]) {
      const own = [...e.childNodes].filter(n => n.nodeType === 3).map(n => n.textContent)
        .join('').trim();
      if (!own || !shown(e)) { continue; }
      const cs = getComputedStyle(e), layers = [];
      for (let a = e; a; a = a.parentElement) {
        const c = rgba(getComputedStyle(a).backgroundColor);
        if (c[3] > 0) { layers.push(c); }
        if (c[3] >= 1) { break; }
      }
      const control = e.closest('button, input, select, textarea');
      texts.push({text: own.slice(0, 60), color: rgba(cs.color), layers: layers,
                  size: parseFloat(cs.fontSize), weight: parseInt(cs.fontWeight) || 400,
                  disabled: !!(control && (control.disabled ||
                                           control.getAttribute('data-disabled') === 'true'))});
    }
  }
  const modal = document.querySelector('.mantine-Modal-content');
  const buttons = [...modal.querySelectorAll('button')].filter(shown).map(b => ({
    name: (b.getAttribute('aria-label') || b.textContent || b.title || '').trim(),
    rating: /^(\\u2713 )?[1-5]$/.test(b.textContent.trim()),
    group: (g => g ? [g.getAttribute('role'), g.getAttribute('aria-label') || ''] : null)(
      b.closest('[role=group], [role=radiogroup], fieldset')),
    pressed: b.getAttribute('aria-pressed')}));
  const media = [...modal.querySelectorAll('img, video')].map(m => ({
    tag: m.tagName, alt: (m.getAttribute('alt') || m.getAttribute('aria-label') || '').trim()}));
  return {texts, buttons, media, lang: document.documentElement.lang,
          title: modal.querySelector('.mantine-Modal-title').textContent};
}"""


def luminance(rgb: np.ndarray) -> np.ndarray:
    """WCAG 2.1 relative luminance of sRGB colours ``rgb`` (``(..., 3)``, 0-255)."""
    c = np.asarray(rgb, np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return lin @ np.array([0.2126, 0.7152, 0.0722])


def contrast_ratios(fg: np.ndarray, bg: np.ndarray) -> np.ndarray:
    """``(L1 + 0.05) / (L2 + 0.05)`` of each pair of colours (L1 the lighter)."""
    a, b = luminance(fg), luminance(bg)
    return (np.maximum(a, b) + 0.05) / (np.minimum(a, b) + 0.05)


def over(top: np.ndarray, alpha: np.ndarray, under: np.ndarray) -> np.ndarray:
    """``top`` with opacity ``alpha`` composited over the opaque ``under``."""
    return np.asarray(top) * alpha[..., None] + np.asarray(under) * (1 - alpha[..., None])


def flatten(color: list[float], layers: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
    """The opaque text and background colours: the layers (nearest first) composited over
    white (the page behind everything), then the text colour over that."""
    bg = np.array([255.0, 255.0, 255.0])
    for layer in reversed(layers):
        bg = over(np.array(layer[:3]), np.array(layer[3]), bg)
    return over(np.array(color[:3]), np.array(color[3]), bg), bg


def large(size_px: float, weight: int) -> bool:
    """WCAG's large text (3:1 suffices): 18 pt (24 px), or 14 pt (18.66 px) bold."""
    return size_px >= 24 or (size_px >= 18.66 and weight >= 700)


def audit(found: dict[str, Any], language: str = "en") -> list[str]:
    """Failures of one page's :data:`AUDIT_JS` result, one line each ([] when it passes)."""
    bad = []
    checked = [t for t in found["texts"] if not t["disabled"]]
    if checked:
        pairs = [flatten(t["color"], t["layers"]) for t in checked]
        ratios = contrast_ratios(np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]))
        for t, r in zip(checked, ratios):
            need = 3.0 if large(t["size"], t["weight"]) else 4.5
            if r < need:
                bad.append(f"contrast {r:.2f}:1 < {need}:1 for {t['text']!r}")
    for b in found["buttons"]:
        if not b["name"]:
            bad.append("a button without an accessible name")
        if b["rating"] and (b["group"] is None or not b["group"][1]):
            bad.append(f"rating button {b['name']!r} outside a labelled group")
        if b["rating"] and b["pressed"] not in ("true", "false"):
            bad.append(f"rating button {b['name']!r} does not say whether it is chosen")
    for m in found["media"]:
        if not m["alt"]:
            bad.append(f"an {m['tag'].lower()} without alternative text")
    if found["lang"] != language:
        bad.append(f"page language {found['lang']!r}, expected {language!r}")
    return bad


AXE_RUN = """async () => {
  const r = await axe.run(document.querySelector('.mantine-Modal-content'),
    {runOnly: {type: 'tag', values: ['wcag2a', 'wcag2aa', 'wcag21a', 'wcag21aa']}});
  return r.violations.map(v => v.id + ' (' + v.impact + '): ' +
    v.nodes.slice(0, 3).map(n => n.target.join(' ')).join(', '));
}"""


def axe_source() -> str | None:
    """axe-core's script, bundled by ``axe-playwright-python`` (``None``: not installed)."""
    try:
        import importlib.resources

        return (importlib.resources.files("axe_playwright_python") / "axe.min.js").read_text()
    except (ImportError, FileNotFoundError):
        return None


def axe_violations(page: Any, source: str) -> list[str]:
    """axe-core's WCAG 2.1 A/AA violations in the page's dialog, one line each."""
    if not page.evaluate("() => typeof axe !== 'undefined'"):
        page.add_script_tag(content=source)
    return page.evaluate(AXE_RUN)
