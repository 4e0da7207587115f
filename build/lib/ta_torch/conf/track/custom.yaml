# any tile string: ta-torch track=custom track.tiles=SSRSSRSSSLSS (or just track.tiles=... on any track)
name: custom
tiles: ???
start: [0.0, 0.0, 0.0]
closed: null
