# 1x1x1 = 1 goal sets per region (the coarseness experiment; c5 is the paper's partition)
_target_: ta_torch.partition.Partition
n_u: 1
n_h: 1
n_v: 1
