// MathJax 3 for pymdownx.arithmatex (generic mode), as MkDocs Material documents it. The
// MathJax script itself is served from the site (javascripts/mathjax/), not from a CDN.
window.MathJax = {
  tex: {
    inlineMath: [["\\(", "\\)"]],
    displayMath: [["\\[", "\\]"]],
    processEscapes: true,
    processEnvironments: true,
    tags: "none"
  },
  options: {
    ignoreHtmlClass: ".*|",
    processHtmlClass: "arithmatex"
  }
};
// Full page loads (no navigation.instant): MathJax typesets each page once at start-up.
