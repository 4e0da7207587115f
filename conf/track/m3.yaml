name: m3
tiles: SSSSSLSLSRSLSLSSSSSL
start: [0.0, 0.0, 0.0]   # x (m), y (m), heading (degrees)
closed: null             # null: detect; true/false: require a lap / an open course
