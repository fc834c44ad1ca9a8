"""Resource limits: every size a file can set, bounded before anything is allocated.

The limits are tied to the machine the tool is built for (2 cores, 24 GiB, no GPU) with a margin: a value
within them fits in memory and finishes; a value beyond them is refused in one line naming the file and
the field (it is almost surely a typo or a crafted file). They are documented in docs/model.md
("Limits"); raise them here, in one place, for a bigger machine.
"""

from __future__ import annotations

# --- files -------------------------------------------------------------------------------------------------
MAX_TEXT_FILE_BYTES = 64 * 2**20  # scenario, settings, city, GeoJSON, summaries, events, campaigns
MAX_BINARY_FILE_BYTES = 2 * 2**30  # checkpoints, measurement logs, ray-tracing cache entries
MAX_NESTING = 64  # TOML / JSON nesting depth (a deeper file is refused before it is parsed)
MAX_ARRAY_ELEMENTS = 2 * 10**8  # one array in an npz or checkpoint (1.6 GB of float64)

# --- scenario ----------------------------------------------------------------------------------------------
MAX_BATTERY_STEPS = 10_000  # moves per flight
MAX_SAMPLES_PER_STEP = 64
MAX_LATTICE_CELLS = 100_000  # UAV grid positions
MAX_CELLS = 4_000_000  # cells of one 2D grid: a ray-traced radio map per node, a localization scan
MAX_CITY_EXTENT_M = 100_000.0  # a city side, metres
MIN_LENGTH_M = 0.01  # step, cell and building sides below a centimetre are refused
MAX_COORDINATE_M = 1e7  # any position, metres (Earth-sized)
MAX_NODES = 1_000
MAX_UAVS = 16  # UAVs of one fleet ([[uavs]])
MAX_JOINT_STATES = 20_000_000  # joint (positions, batteries) states of the exact fleet DP (~160 MB per table)
MAX_BUILDINGS = 200_000
MAX_ABS_DB = 1_000.0  # powers, gains, noise (dB / dBm): beyond this the numbers are not radio
MAX_SIGMA_DB = 100.0  # shadowing standard deviation
MAX_PLAN_STATES = 200_000_000  # lattice positions x battery half units: the DP and safety tables (~4 GB)
MAX_SAMPLE_LINKS = 100_000_000  # sample points x nodes: the world's LoS and gain tables (~2 GB)
MAX_SUITE_SCENARIOS = 10_000  # scenarios of one generated suite
MAX_BUILDING_HEIGHT_M = 1_000.0  # a building (the tallest on Earth is 828 m); GeoJSON heights and levels too
MAX_MESH_CELLS = 50_000_000  # grid cells of one cluster of touching boxes when the city is meshed
MAX_GAIN_DB = 0.0  # a measured channel gain (received minus sent power): above it, not a path-loss channel
MAX_LOS_ENTRIES = 50_000_000  # (cell, building) pairs and cells of the line-of-sight grid index (~800 MB)
MAX_IN_FLIGHT_ENTRIES = 30_000_000  # (candidate node position, sample point) pairs the in-flight learner tabulates

# --- learning and agents -----------------------------------------------------------------------------------
MAX_BUFFER = 10_000_000  # replay transitions
MAX_NETWORK_PARAMS = 50_000_000  # weights of one network
MAX_HIDDEN = 65_536  # width of one layer
MAX_LAYERS = 64
MAX_PARTICLES = 100_000
MAX_ITERATIONS = 10_000_000  # epochs, PSO iterations, gradient steps, episodes
MAX_BATCH = 1_000_000
MAX_THREADS = 256  # torch threads of one process
MAX_REPEATS = 1_000  # small counts of repeated work: posterior draws, restarts, rounds, L-BFGS memory
MAX_FLIGHT_ID = 10**9  # measurement flight ids (logs, campaigns; exact in float64): import and export agree
MAX_ABS_STATE_VALUE = 1e30  # any real number in a run checkpoint (weights, moments, rewards, times)
