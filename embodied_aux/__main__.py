from embodied_aux.cli import main

main()
