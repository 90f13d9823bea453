# paper-calibrated: simulated children fitted to the AT-POMDP study's published figures
# (paper-targets.yaml) by `atpomdp study calibrate --targets paper`; see calibration below.
params: paper
scales:
  knowledge_gain: 0.458094
  engagement_gain: 0.778959
  engagement_loss: 2.52558
timing:
  level_seconds:
  - 29.2941
  - 43.9411
  - 65.9116
  - 87.8822
  - 117.176
  pace_sigma: 0.322179
  attempt_sigma: 0.3
  retry_factor: 0.7
  rapid_guess_share: 0.5
  rapid_guess_seconds: 5.0
  rapid_guess_sigma: 0.5
  off_task_factor: 3.0
  off_task_sigma: 0.4
  help_seconds:
  - 2.27388
  - 136.433
  - 68.2163
  - 17.0541
  - 28.4235
  - 68.2163
  help_sigma: 0.25
  minimum_seconds: 1.0
initial_knowledge:
- 0.413369
- 0.232144
- 0.217792
- 0.136695
variation: 0.209387
calibration:
  targets: targets 'paper-targets.yaml'
  per_arm: 80
  seeds:
  - 0
  - 1
  objective: 36.7183
  start_objective: 181.7599
  evaluations: 160
  fit:
  - target: pretest_mean [fixed]
    value: 0.44
    simulated: 0.3816
    spread: 0.0263
    se: 0.0524
    distance: -1.115
  - target: pretest_sd [fixed]
    value: 0.31
    simulated: 0.2855
    spread: 0.0034
    se: 0.0362
    distance: -0.677
  - target: pretest_mean [pomdp]
    value: 0.3
    simulated: 0.3509
    spread: 0.0375
    se: 0.0815
    distance: 0.624
  - target: pretest_sd [pomdp]
    value: 0.36
    simulated: 0.2572
    spread: 0.007
    se: 0.0395
    distance: -2.599
  - target: posttest_mean [fixed]
    value: 0.54
    simulated: 0.5555
    spread: 0.0604
    se: 0.0596
    distance: 0.26
  - target: posttest_sd [fixed]
    value: 0.28
    simulated: 0.2959
    spread: 0.0075
    se: 0.0457
    distance: 0.347
  - target: posttest_mean [pomdp]
    value: 0.53
    simulated: 0.6028
    spread: 0.0481
    se: 0.0711
    distance: 1.024
  - target: posttest_sd [pomdp]
    value: 0.3
    simulated: 0.2805
    spread: 0.0131
    se: 0.0322
    distance: -0.606
  - target: help_per_child_mean [fixed]
    value: 19.43
    simulated: 20.6114
    spread: 1.7462
    se: 1.903
    distance: 0.621
  - target: help_per_child_sd [fixed]
    value: 5.0
    simulated: 10.6289
    spread: 0.4153
    se: 1.67
    distance: 3.371
  - target: help_per_child_mean [pomdp]
    value: 19.57
    simulated: 19.4684
    spread: 1.7901
    se: 2.9448
    distance: -0.035
  - target: help_per_child_sd [pomdp]
    value: 10.82
    simulated: 9.9554
    spread: 0.7264
    se: 1.0014
    distance: -0.863
  - target: attempt_accuracy [all]
    value: 0.412
    simulated: 0.5474
    spread: 0.0616
    se: 0.0602
    distance: 2.249
  - target: share_accuracy_below (t=0.2) [pomdp]
    value: 0.143
    simulated: 0.1709
    spread: 0.0627
    se: 0.1205
    distance: 0.231
  - target: share_accuracy_above (t=0.9) [pomdp]
    value: 0.071
    simulated: 0.0696
    spread: 0.009
    se: 0.0842
    distance: -0.016
  - target: attempts_per_session_accuracy_below (t=0.2) [pomdp]
    value: 8.8
    simulated: 9.0435
    spread: 0.2779
    se: 0.632
    distance: 0.385
  - target: attempts_per_session_accuracy_above (t=0.9) [pomdp]
    value: 22.8
    simulated: 15.7833
    spread: 3.7005
    se: 2.4046
    distance: -2.918
