# paper-calibrated: simulated children fitted to the AT-POMDP study's published figures
# (paper-targets.yaml) by `atpomdp study calibrate --targets paper`, in three runs each started
# from the last fit (the first from the `paper` preset with the default population settings),
# 80 children per arm and seeds 0 and 1; what the last run reached is under calibration below.
params: paper
scales:
  knowledge_gain: 0.398878
  engagement_gain: 0.60079
  engagement_loss: 3.76757
variation: 0.197649
initial_knowledge:
- 0.374275
- 0.243782
- 0.262986
- 0.118957
test_accuracy:
- 0.17455
- 0.44409
- 0.689958
- 0.915143
test_strategy:
- 0.117498
- 0.392181
- 0.642527
- 0.871634
timing:
  level_seconds:
  - 27.5428
  - 41.3142
  - 61.9712
  - 82.6284
  - 110.171
  pace_sigma: 0.313899
  attempt_sigma: 0.3
  retry_factor: 0.7
  rapid_guess_share: 0.5
  rapid_guess_seconds: 5.0
  rapid_guess_sigma: 0.5
  off_task_factor: 3.0
  off_task_sigma: 0.4
  help_seconds:
  - 2.65255
  - 159.153
  - 79.5764
  - 19.8941
  - 33.1569
  - 79.5764
  help_sigma: 0.25
  minimum_seconds: 1.0
calibration:
  targets: targets 'paper-targets.yaml'
  per_arm: 80
  seeds:
  - 0
  - 1
  objective: 22.7036
  start_objective: 24.7652
  evaluations: 120
  fit:
  - target: pretest_mean [fixed]
    value: 0.44
    simulated: 0.4505
    spread: 0.0564
    se: 0.0764
    distance: 0.137
  - target: pretest_sd [fixed]
    value: 0.31
    simulated: 0.2739
    spread: 0.0046
    se: 0.0339
    distance: -1.065
  - target: pretest_mean [pomdp]
    value: 0.3
    simulated: 0.4062
    spread: 0.0281
    se: 0.085
    distance: 1.249
  - target: pretest_sd [pomdp]
    value: 0.36
    simulated: 0.2908
    spread: 0.0057
    se: 0.04
    distance: -1.729
  - target: posttest_mean [fixed]
    value: 0.54
    simulated: 0.5635
    spread: 0.0462
    se: 0.0777
    distance: 0.303
  - target: posttest_sd [fixed]
    value: 0.28
    simulated: 0.2743
    spread: 0.0081
    se: 0.0416
    distance: -0.137
  - target: posttest_mean [pomdp]
    value: 0.53
    simulated: 0.584
    spread: 0.0396
    se: 0.0757
    distance: 0.714
  - target: posttest_sd [pomdp]
    value: 0.3
    simulated: 0.3041
    spread: 0.0264
    se: 0.0406
    distance: 0.101
  - target: help_per_child_mean [fixed]
    value: 19.43
    simulated: 19.4824
    spread: 1.7882
    se: 2.5092
    distance: 0.021
  - target: help_per_child_sd [fixed]
    value: 5.0
    simulated: 8.804
    spread: 0.1751
    se: 1.2524
    distance: 3.037
  - target: help_per_child_mean [pomdp]
    value: 19.57
    simulated: 19.1169
    spread: 0.5326
    se: 2.5963
    distance: -0.175
  - target: help_per_child_sd [pomdp]
    value: 10.82
    simulated: 9.3377
    spread: 0.3386
    se: 1.3362
    distance: -1.109
  - target: attempt_accuracy [all]
    value: 0.412
    simulated: 0.4886
    spread: 0.0437
    se: 0.0529
    distance: 1.447
  - target: share_accuracy_below (t=0.2) [pomdp]
    value: 0.143
    simulated: 0.2792
    spread: 0.0643
    se: 0.1166
    distance: 1.169
  - target: share_accuracy_above (t=0.9) [pomdp]
    value: 0.071
    simulated: 0.0649
    spread: 0.0184
    se: 0.0686
    distance: -0.088
  - target: attempts_per_session_accuracy_below (t=0.2) [pomdp]
    value: 8.8
    simulated: 8.2642
    spread: 0.1135
    se: 0.9968
    distance: -0.538
  - target: attempts_per_session_accuracy_above (t=0.9) [pomdp]
    value: 22.8
    simulated: 14.075
    spread: 5.0558
    se: 5.9806
    distance: -1.459
