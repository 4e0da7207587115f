_target_: ta_torch.partition.Partition
n_u: 5
n_h: 5
n_v: 4
