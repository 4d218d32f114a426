"""SIG: silhouette signatures matched by a variant of the Earth Mover's Distance.

Modules: ``boundary`` (tracing, polar coordinates), ``persistence`` (Algorithm 1),
``signature`` (segments -> signature), ``emd`` (the dissimilarity and its exact
solver), ``index`` (database of signatures with the section-6 speed-ups),
``methods`` (the recognizers ``sig``, ``sig-exact``, ``sig-depth``), ``debugview``.
"""
