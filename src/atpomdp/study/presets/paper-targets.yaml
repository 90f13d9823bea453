# The children of the AT-POMDP study (Ramachandran, Sebo and Scassellati, AAAI 2019), as
# published: 28 fourth-graders in the analysis (a perfect pretest and a non-compliant child
# excluded), 14 per arm, five 15-minute sessions, the tutor planning with the paper's model.
# The normalised learning gains and the policies' disagreement are not targets: they are what a
# simulated rerun of the study is compared with.
study:
  per_arm: 14
  sessions: 5
  minutes: 15
  planner: paper
targets:
  # Participants: pretest, by arm.
  - {moment: pretest_mean, arm: fixed, value: 0.44, note: "fixed pretest M = .44"}
  - {moment: pretest_sd, arm: fixed, value: 0.31, note: "fixed pretest SD = .31"}
  - {moment: pretest_mean, arm: pomdp, value: 0.30, note: "AT-POMDP pretest M = .30"}
  - {moment: pretest_sd, arm: pomdp, value: 0.36, note: "AT-POMDP pretest SD = .36"}
  # Learning gains results: posttest, by arm.
  - {moment: posttest_mean, arm: fixed, value: 0.54, note: "fixed posttest M = .54"}
  - {moment: posttest_sd, arm: fixed, value: 0.28, note: "fixed posttest SD = .28"}
  - {moment: posttest_mean, arm: pomdp, value: 0.53, note: "AT-POMDP posttest M = .53"}
  - {moment: posttest_sd, arm: pomdp, value: 0.30, note: "AT-POMDP posttest SD = .30"}
  # Action selection: help actions (no-action decisions included) per child over five sessions.
  - {moment: help_per_child_mean, arm: fixed, value: 19.43, note: "fixed M = 19.43 help actions"}
  - {moment: help_per_child_sd, arm: fixed, value: 5.00, note: "fixed SD = 5.00"}
  - {moment: help_per_child_mean, arm: pomdp, value: 19.57, note: "AT-POMDP M = 19.57 help actions"}
  - {moment: help_per_child_sd, arm: pomdp, value: 10.82, note: "AT-POMDP SD = 10.82"}
  # Case studies: the whole sample's attempt accuracy, and three AT-POMDP children of 14.
  - {moment: attempt_accuracy, arm: all, value: 0.412, note: "41.2% attempt accuracy of the entire sample"}
  - moment: share_accuracy_below
    threshold: 0.2
    arm: pomdp
    value: 0.143
    note: "2 of 14 under 20% right: P25 (19.1%) and P12 (9.8%)"
  - moment: share_accuracy_above
    threshold: 0.9
    arm: pomdp
    value: 0.071
    note: "1 of 14 over 90% right: P11 (92.1%)"
  - moment: attempts_per_session_accuracy_below
    threshold: 0.2
    arm: pomdp
    value: 8.8
    note: "P25 9.4 and P12 8.2 attempts a session"
  - moment: attempts_per_session_accuracy_above
    threshold: 0.9
    arm: pomdp
    value: 22.8
    note: "P11: 114 attempts over 5 sessions"
