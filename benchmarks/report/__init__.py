"""The report of a run: the leaderboard JSON and its schema (``leaderboard``, ``schemas/``), its statistics
(``stats``), tables (``table``), plots (``plots``) and HTML page (``html``); ``publish`` writes them all."""
