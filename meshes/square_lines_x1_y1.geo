// The paper's 2 x 2 plate (origin at a corner) with the lines Y = 1 and X = 1 crossing at the
// centre (edge3).
// The same names and tags as fvk_dolfinx.geometry.paper_plate(comm, "lines_x1_y1").
// Mesh it with e.g.: gmsh -setnumber Parameters/h 0.05 square_lines_x1_y1.geo -2 -o plate.msh
SetFactory("OpenCASCADE");
h = DefineNumber[0.1, Name "Parameters/h"];
Mesh.MeshSizeMax = h;
e = 1e-6;  // tolerance of the bounding boxes that select entities after the fragment

Rectangle(1) = {0, 0, 0, 2, 2};
Point(100) = {1, 1, 0};
Point(101) = {0, 1, 0};
Point(102) = {2, 1, 0};
Line(101) = {101, 102};
Point(103) = {1, 0, 0};
Point(104) = {1, 2, 0};
Line(102) = {103, 104};
BooleanFragments{ Surface{1}; Delete; }{ Curve{101, 102}; Point{100}; Delete; }

Physical Surface("bulk", 1) = Surface{:};
Physical Curve("bottom", 1) = Curve In BoundingBox{-e, -e, -e, 2 + e, e, e};
Physical Curve("right", 2) = Curve In BoundingBox{2 - e, -e, -e, 2 + e, 2 + e, e};
Physical Curve("top", 3) = Curve In BoundingBox{-e, 2 - e, -e, 2 + e, 2 + e, e};
Physical Curve("left", 4) = Curve In BoundingBox{-e, -e, -e, e, 2 + e, e};
Physical Curve("line_y1", 5) = Curve In BoundingBox{-e, 1 - e, -e, 2 + e, 1 + e, e};
Physical Curve("line_x1", 6) = Curve In BoundingBox{1 - e, -e, -e, 1 + e, 2 + e, e};
Physical Point("centre", 1) = Point In BoundingBox{1 - e, 1 - e, -e, 1 + e, 1 + e, e};
Physical Point("bottom_left", 2) = Point In BoundingBox{-e, -e, -e, e, e, e};
Physical Point("bottom_right", 3) = Point In BoundingBox{2 - e, -e, -e, 2 + e, e, e};
Physical Point("top_right", 4) = Point In BoundingBox{2 - e, 2 - e, -e, 2 + e, 2 + e, e};
Physical Point("top_left", 5) = Point In BoundingBox{-e, 2 - e, -e, e, 2 + e, e};
