# 1x1x1 = 1 goal set per region: one option per region, the plain decomposition
_target_: ta_torch.partition.Partition
n_u: 1
n_h: 1
n_v: 1
