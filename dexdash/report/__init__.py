"""A run's shareable report: one self-contained HTML page (inline CSS, SVG plots and poster
frames; no request leaves it) with the settings, the success rate and its interval, the
dashboard's plots and a row per episode (`report_page`), for `dexdash report` and
`GET /api/jobs/{id}/report`."""
