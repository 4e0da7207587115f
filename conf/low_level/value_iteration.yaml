_target_: ta_torch.learners.settings.ValueIteration
max_sweeps: 300      # per block (a tile of the track, or an option frame)
tol: 0.001           # steps: stop a block when no value moves more than this
chunk_nodes: 16384   # nodes per Gauss-Seidel chunk at most (memory bound; see value_iteration.CHUNK_FLOATS)
stops_first: true    # Gauss-Seidel within a position too: stopped nodes first, then those that stop there
alternate: false     # true: sweep direction alternates (exit first, then entry first): fewer sweeps for options
                     # on the SPEC grid (17 against 22 on a turn), more on coarse grids (flat m1, dx=0.125: 416 against 231)
