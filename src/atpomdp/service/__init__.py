"""The study's services, between the web app (and the CLI) and storage: each function is one
rule of the study or of the researchers' accounts, carried out in one transaction through
:class:`~atpomdp.storage.SqlStore`.

- :mod:`atpomdp.service.accounts`: passwords, researcher accounts, login sessions kept on the
  server, first-account set-up tokens.
- :mod:`atpomdp.service.study`: creating students (join codes, balanced randomisation), when a
  pretest or posttest may be entered or set, recording a test result.
- :mod:`atpomdp.service.policies`: fitting the model to the study's log and solving a policy
  from the fit (in the background), switching the study's policy between sessions (logged).

Nothing here knows about HTTP; the web layer parses a request, calls one function, renders.
"""
