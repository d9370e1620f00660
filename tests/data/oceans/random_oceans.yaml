# Random in-class oceans for the flow benchmark (bench/flow_oceans.py) and its CI profile
# (tests/test_oceans.py: the first three of each geometry). Each entry is a scenario geometry
# (a shipped scenario: its starts, target, formation and obstacles) and 50 values of
# flow.random.seed; `flow.truth: random` draws the rest (dtrepro/oceans.py). The noise seed is
# the scenario's own. Seeds differ per geometry so no two geometries share a draw sequence.
geometries:
  pool:
    seeds: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10,
            11, 12, 13, 14, 15, 16, 17, 18, 19, 20,
            21, 22, 23, 24, 25, 26, 27, 28, 29, 30,
            31, 32, 33, 34, 35, 36, 37, 38, 39, 40,
            41, 42, 43, 44, 45, 46, 47, 48, 49, 50]
  lake:
    seeds: [1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010,
            1011, 1012, 1013, 1014, 1015, 1016, 1017, 1018, 1019, 1020,
            1021, 1022, 1023, 1024, 1025, 1026, 1027, 1028, 1029, 1030,
            1031, 1032, 1033, 1034, 1035, 1036, 1037, 1038, 1039, 1040,
            1041, 1042, 1043, 1044, 1045, 1046, 1047, 1048, 1049, 1050]
  sea:
    seeds: [2001, 2002, 2003, 2004, 2005, 2006, 2007, 2008, 2009, 2010,
            2011, 2012, 2013, 2014, 2015, 2016, 2017, 2018, 2019, 2020,
            2021, 2022, 2023, 2024, 2025, 2026, 2027, 2028, 2029, 2030,
            2031, 2032, 2033, 2034, 2035, 2036, 2037, 2038, 2039, 2040,
            2041, 2042, 2043, 2044, 2045, 2046, 2047, 2048, 2049, 2050]
