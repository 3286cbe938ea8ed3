"""The paper's reported numbers (Giammarino et al., TMLR 2024), for our tables to stand next to.

Final return, mean and std over 6 seeds. Keys are our `train.py --algo` names; "_no_gp"
is the same algorithm without the discriminator's gradient penalty (table_IL-IfO).
"""

# Expert returns (used to normalise and for the 75%-of-expert threshold).
EXPERT_RETURNS = {
    "cup_catch": 980.0, "finger_spin": 932.0, "cartpole_swingup": 881.0,
    "cartpole_balance": 990.0, "pendulum_swingup": 845.0, "walker_walk": 960.0,
    "walker_stand": 980.0, "walker_run": 640.0, "hopper_stand": 920.0, "hopper_hop": 217.0,
    "quadruped_walk": 970.0, "quadruped_run": 950.0, "cheetah_run": 900.0,
}

_TASKS = tuple(EXPERT_RETURNS)


def _table(*columns):
    return {task: value for task, value in zip(_TASKS, columns) if value is not None}


# table_V-IfO, table_V-IL, table_IL-IfO (rows in the order of EXPERT_RETURNS)
RESULTS = {
    "bc": _table((971, 9.7), (542, 219), (329, 25.0), (648, 36.4), (427, 142), (723, 137), (871, 77.7),
                 (133, 27.8), (398, 96.4), (45.9, 22.1), (337, 50.5), (340, 75.2), (106, 26.3)),
    "laifo": _table((967, 7.6), (926, 10.7), (873, 3.6), (878, 239), (786, 70.4), (960, 2.2), (961, 20.0),
                    (618, 4.6), (800, 46.7), (206, 8.5), (594, 92.9), (516, 132), (773, 41.2)),
    "patchail": _table((804, 357), (885, 30.8), (842, 6.7), (966, 5.5), (829, 23.7), (955, 7.0), (971, 10.5),
                       (569, 53.2), (867, 33.9), (191, 13.0), (263, 242), (471, 219), (695, 312)),
    "lail": _table((962, 18.0), (775, 345), (873, 3.0), (982, 1.6), (825, 45.1), (946, 8.5), (893, 106),
                   (625, 5.1), (764, 111), (208, 3.1), (500, 182), (697, 102), (811, 67.9)),
    "dac": _table((974, 2.2), (939, 14.2), (717, 321), (989, 2.3), (849, 25.1), (957, 5.1), (985, 3.0),
                  (636, 4.4), (812, 126), (213, 2.0), (943, 29.0), (919, 13.4), (871, 33.9)),
    "dacfo": _table((971, 3.9), (913, 11.8), (715, 320), (987, 1.1), (621, 320), (957, 4.3), (982, 4.6),
                    (636, 4.4), (796, 176), (212, 1.9), (826, 175), (870, 91.7), (710, 355)),
    "dac_no_gp": _table((746, 302), (918, 3.1), (477, 259), (278, 265), (832, 38.5), (920, 40.1), (857, 192),
                        (51.5, 15.5), (335, 152), (208, 6.7), (126, 50.1), (109, 62.3), (152, 288)),
    "dacfo_no_gp": _table((859, 143), (925, 4.9), (284, 312), (837, 303), (851, 26.0), (919, 67.8), (986, 3.0),
                          (42.2, 9.8), (361, 138), (163, 81.8), (207, 73.8), (133, 61.6), (31.4, 20.4)),
}

# Which paper table each algorithm's numbers come from.
TABLE_OF = {"bc": "table_V-IfO", "laifo": "table_V-IfO", "patchail": "table_V-IfO", "lail": "table_V-IL",
            "dac": "table_IL-IfO", "dacfo": "table_IL-IfO", "dac_no_gp": "table_IL-IfO",
            "dacfo_no_gp": "table_IL-IfO"}

# table_V-IfO's last column: wall-clock time to 75% of the expert's return, LAIfO / PatchAIL-W
# (quadruped_walk and quadruped_run: "NA", no algorithm got there).
WALLCLOCK_RATIO_LAIFO_PATCHAIL = _table(0.69, 0.67, 0.63, 0.61, 0.90, 0.15, 0.27, 0.22, 0.16, 0.16, None, None, 0.46)
