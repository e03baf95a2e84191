# singlemarkersoriginal.jpg: DICT_6X6_250 single markers (printed size not documented; 5 cm assumed)
dictionary: DICT_6X6_250
size_m: 0.05
