"""A run you can look at: the offline HTML page of a refine, pipeline or batch run
(:func:`mirefine.report.page.write_report`)."""
