"""Learning the AT-POMDP's parameters from event logs (beside :mod:`atpomdp.study`).

- :mod:`atpomdp.fitting.sequences`: a log as each child's (help action, observation) steps,
  rebuilt with the deployed rules;
- :mod:`atpomdp.fitting.hmm`: forward-backward over the model's T and O, vectorised over children;
- :mod:`atpomdp.fitting.parameters`: the parameter file's learnable fields as one vector;
- :mod:`atpomdp.fitting.estimator`: :class:`ATPOMDPEstimator`, maximum likelihood with intervals;
- :mod:`atpomdp.fitting.evaluate`: the held-out comparison with pyBKT and a majority baseline;
- :mod:`atpomdp.fitting.report`: the fit report;
- :mod:`atpomdp.fitting.simulate`: children who follow the model exactly, for parameter recovery.
"""

from atpomdp.fitting.estimator import ATPOMDPEstimator

__all__ = ["ATPOMDPEstimator"]
