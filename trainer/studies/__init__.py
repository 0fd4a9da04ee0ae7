"""Controlled studies that train or load several rows and compare them on one test set:
``study rotation`` (:mod:`.rotation`, its outputs :mod:`.rotation_report`), ``study compare``
(:mod:`.compare`, :mod:`.compare_report`) and ``study transfer`` (:mod:`.transfer`,
:mod:`.transfer_data`, :mod:`.transfer_report`); what they share is :mod:`.common` (data sets,
rows, scoring, the CSV writer). docs/studies.md tells how to run them."""
