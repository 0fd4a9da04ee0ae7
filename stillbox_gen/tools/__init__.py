"""Commands that read a dataset after it is made: ``verify`` (:mod:`.verify`, with
:mod:`.reproject`), ``export`` (:mod:`.export`, :mod:`.export_wds`), ``preview``
(:mod:`.preview`), ``stats`` (:mod:`.stats`, :mod:`.stats_figure`) and ``doctor``
(:mod:`.doctor`)."""
