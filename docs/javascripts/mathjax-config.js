// MathJax 3 for pymdownx.arithmatex (generic mode), as MkDocs Material documents it. The
// MathJax script itself is served from the site (javascripts/mathjax/), not from a CDN.
// The Markdown pages mark their math (class "arithmatex", \( \) and \[ \]); the tutorials
// (notebooks rendered by mkdocs-jupyter) write $ and $$ in their Markdown cells, so on
// those pages MathJax reads the whole page with those delimiters (code is never read).
// The script runs at the end of the body: the page is there to look at.
(function () {
  const notebook = document.querySelector(".jupyter-wrapper") !== null;
  window.MathJax = {
    tex: {
      inlineMath: notebook ? [["$", "$"], ["\\(", "\\)"]] : [["\\(", "\\)"]],
      displayMath: notebook ? [["$$", "$$"], ["\\[", "\\]"]] : [["\\[", "\\]"]],
      processEscapes: true,
      processEnvironments: true,
      tags: "none"
    },
    options: notebook ? {} : { ignoreHtmlClass: ".*|", processHtmlClass: "arithmatex" }
  };
})();
// Full page loads (no navigation.instant): MathJax typesets each page once at start-up.
