"""The paper's figures from trained models: the detector and psi (``embedding``, Fig. 5-6), phi's predictions
(``forward``, Fig. 7-9), planning against the references (``planning``), and their plots."""
