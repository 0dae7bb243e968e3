<edges>
    <edge id="N_in" from="N_entry" to="C" numLanes="1" speed="15" width="3.2"/>
    <edge id="E_in" from="E_entry" to="C" numLanes="1" speed="15" width="3.2"/>
    <edge id="S_in" from="S_entry" to="C" numLanes="1" speed="15" width="3.2"/>
    <edge id="W_in" from="W_entry" to="C" numLanes="1" speed="15" width="3.2"/>
    <edge id="N_out" from="C" to="N_exit" numLanes="1" speed="15" width="3.2"/>
    <edge id="E_out" from="C" to="E_exit" numLanes="1" speed="15" width="3.2"/>
    <edge id="S_out" from="C" to="S_exit" numLanes="1" speed="15" width="3.2"/>
    <edge id="W_out" from="C" to="W_exit" numLanes="1" speed="15" width="3.2"/>
</edges>
