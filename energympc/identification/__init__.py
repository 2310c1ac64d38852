"""Identification: the report's bench pipeline (2.2), a current-vs-throttle fit (6.1) and a
synthetic twin of the bench. See :func:`pipeline.identify` and :func:`current.fit_current`."""
