"""The dashboard page: `index.html`, `app.js` and `style.css`, served by `dexdash serve`.

The page lives at the top of the repository and is installed as the package `dexdash.web`,
so that a wheel install and an editable one serve the same files.
"""
