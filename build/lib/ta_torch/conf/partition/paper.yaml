# 5x5x4 = 100 goal sets per region: the paper's partition (the default)
_target_: ta_torch.partition.Partition
n_u: 5
n_h: 5
n_v: 4
