// MathJax settings for pymdownx.arithmatex (generic mode): \( \) inline, \[ \] display.
// The SVG output needs no font files, so math renders from disk and offline (docs/hooks/offline_math.py).
window.MathJax = {
  tex: { inline: [["\\(", "\\)"]], display: [["\\[", "\\]"]], processEscapes: true, processEnvironments: true },
  svg: { fontCache: "global" },
  options: { ignoreHtmlClass: ".*|", processHtmlClass: "arithmatex" },
};
document$.subscribe(() => { if (MathJax.typesetPromise) { MathJax.typesetPromise(); } });
