"""Pictures of a calibration report: self-contained HTML (inline SVG) or a PNG page (OpenCV).

``camcal report report.json --output report.html`` (or ``.png``). The report JSON
is what ``camcal calibrate --report`` writes (see :mod:`.data` for what each
picture needs); no matplotlib.

Modules: :mod:`.schema` (the versioned report: the one producer
``build_report``, the JSON encoding ``dumps``, the one-line ``summary_line``),
:mod:`.truth` (errors against a synthetic ground truth), :mod:`.data` (reading
and checking the JSON), :mod:`.plots` (the
pictures as backend-neutral drawings), :mod:`.tables` (summary and parameter
table text), :mod:`.html` and :mod:`.png` (the two outputs).
"""
