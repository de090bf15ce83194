<?xml version="1.0" encoding="utf-8"?>
<!-- Hard contacts: a closed room [-2,2] x [0,2.5] x [-2,2] (y up, walls
     facing in) holding the geometry where hemicubes at patch centroids go
     wrong. A lamp whose emitting globe (radius 0.25) interpenetrates its
     barrel shade (radius 0.2), as the 2007 bulbs do; an emitting panel whose
     top lies 1 mm under the ceiling; a box resting on the floor; a ball
     half sunk into the top of the box. Every surface but the room's walls
     belongs to a closed body, so every row of a patch that sees only front
     faces sums to 1, and a patch inside another body sees nothing. -->
<scene>
  <head>
    <camera eye="0,1.4,1.9" target="0,.8,-1" up="0,1,0" fov="70"/>
    <objectdef name="room">
      <triangleset name="floor" reflectivity=".6,.5,.4">
        <triangle>
          <vertex x="-2" y="0" z="-2"/>
          <vertex x="-2" y="0" z="2"/>
          <vertex x="2" y="0" z="-2"/>
        </triangle>
        <trianglenext>
          <vertex x="2" y="0" z="2"/>
        </trianglenext>
      </triangleset>
      <triangleset name="ceiling" reflectivity=".8,.8,.8">
        <triangle>
          <vertex x="-2" y="2.5" z="-2"/>
          <vertex x="2" y="2.5" z="-2"/>
          <vertex x="-2" y="2.5" z="2"/>
        </triangle>
        <trianglenext>
          <vertex x="2" y="2.5" z="2"/>
        </trianglenext>
      </triangleset>
      <triangleset name="back-wall" reflectivity=".7,.7,.7">
        <triangle>
          <vertex x="-2" y="0" z="-2"/>
          <vertex x="2" y="0" z="-2"/>
          <vertex x="-2" y="2.5" z="-2"/>
        </triangle>
        <trianglenext>
          <vertex x="2" y="2.5" z="-2"/>
        </trianglenext>
      </triangleset>
      <triangleset name="front-wall" reflectivity=".7,.7,.7">
        <triangle>
          <vertex x="-2" y="0" z="2"/>
          <vertex x="-2" y="2.5" z="2"/>
          <vertex x="2" y="0" z="2"/>
        </triangle>
        <trianglenext>
          <vertex x="2" y="2.5" z="2"/>
        </trianglenext>
      </triangleset>
      <triangleset name="left-wall" reflectivity=".7,.3,.3">
        <triangle>
          <vertex x="-2" y="0" z="-2"/>
          <vertex x="-2" y="2.5" z="-2"/>
          <vertex x="-2" y="0" z="2"/>
        </triangle>
        <trianglenext>
          <vertex x="-2" y="2.5" z="2"/>
        </trianglenext>
      </triangleset>
      <triangleset name="right-wall" reflectivity=".3,.7,.3">
        <triangle>
          <vertex x="2" y="0" z="-2"/>
          <vertex x="2" y="0" z="2"/>
          <vertex x="2" y="2.5" z="-2"/>
        </triangle>
        <trianglenext>
          <vertex x="2" y="2.5" z="2"/>
        </trianglenext>
      </triangleset>
    </objectdef>
    <objectdef name="bulb">
      <globe emission="6,5.5,4.5" reflectivity=".8,.8,.8"/>
    </objectdef>
    <objectdef name="shade">
      <barrel reflectivity=".5,.5,.5"/>
    </objectdef>
    <objectdef name="panel">
      <cuboid emission="8,8,8" reflectivity=".8,.8,.8"/>
    </objectdef>
    <objectdef name="box">
      <cuboid reflectivity=".3,.4,.7"/>
    </objectdef>
    <objectdef name="ball">
      <globe reflectivity=".8,.6,.2"/>
    </objectdef>
  </head>
  <body>
    <object name="room"/>
    <!-- the lamp: a barrel shade 0.4 wide and 0.5 tall around a globe
         0.5 across, both centred at (1.2, 1.2, -1.2) -->
    <translate dx="1.2" dy="1.2" dz="-1.2">
      <scale dx=".4" dy=".5" dz=".4">
        <object name="shade"/>
      </scale>
      <scale dx=".5" dy=".5" dz=".5">
        <object name="bulb"/>
      </scale>
    </translate>
    <!-- the panel: 0.8 x 0.02 x 0.8, its top 1 mm under the ceiling -->
    <translate dy="2.489">
      <scale dx=".8" dy=".02" dz=".8">
        <object name="panel"/>
      </scale>
    </translate>
    <!-- a box 0.8 on a side resting on the floor -->
    <translate dx="-.8" dy=".4" dz="-.6">
      <scale dx=".8" dy=".8" dz=".8">
        <object name="box"/>
      </scale>
    </translate>
    <!-- a ball of radius 0.3 centred on the box's top face: half sunk -->
    <translate dx="-.8" dy=".8" dz="-.6">
      <scale dx=".6" dy=".6" dz=".6">
        <object name="ball"/>
      </scale>
    </translate>
  </body>
</scene>
