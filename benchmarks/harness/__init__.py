"""The harness: what a run is (``spec``), how it runs and resumes (``runner``, ``store``), where its jobs run
(``executors``, ``worker``, ``evaluation``), and the named runs (``presets``)."""
